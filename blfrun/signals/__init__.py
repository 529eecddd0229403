"""Piecewise signals with exact derivatives, their packed compiled form and their guaranteed bounds."""
