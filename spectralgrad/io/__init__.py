"""Image input and output, and the export of beam paths."""
