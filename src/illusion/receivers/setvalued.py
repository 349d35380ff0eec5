"""The set-valued receiver (bounded noise): filled in by the set-valued work."""
