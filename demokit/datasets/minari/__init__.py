"""Export to and import from Minari datasets."""
