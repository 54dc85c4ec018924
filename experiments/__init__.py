"""Work beside the package that is not part of it: see README.md in each folder."""
