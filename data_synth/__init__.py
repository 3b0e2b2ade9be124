"""Synthetic CCTA phantoms."""
