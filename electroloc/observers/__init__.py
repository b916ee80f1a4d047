"""Observer (filter) implementations, registered in the electroloc.observers entry-point group."""
