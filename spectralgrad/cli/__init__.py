"""The command line: `spectralgrad render|info|trace|fit|aim|view`."""
