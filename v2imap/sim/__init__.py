"""The built-in synthetic intersection with exact ground truth."""
