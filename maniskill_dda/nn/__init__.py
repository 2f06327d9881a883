"""Shared neural-network building blocks used by every policy."""
