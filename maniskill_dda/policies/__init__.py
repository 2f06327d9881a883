"""Policy interface, registry and checkpoint I/O."""
