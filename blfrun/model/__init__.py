"""Scenario → model: the plant, the blocks (admittance, barriers, controller, departures), the loop."""
