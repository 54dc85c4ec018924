"""Intent decoders that were measured and did not earn a place in the package (see README.md)."""
