"""Demo collection, keypose annotations and datasets."""
