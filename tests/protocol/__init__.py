"""Protocol-layer tests: REST and gRPC against real servers."""
