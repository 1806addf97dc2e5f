"""Flight operations: pre-flight checks, a synchronised start, live monitoring, abort, the flown-vs-planned report."""
