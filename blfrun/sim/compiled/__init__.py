"""The compiled engine: the two-link and serial-chain kernels around the one compiled loop."""
