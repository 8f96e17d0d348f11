"""Generated gRPC stubs (see service/protocol/grpc/converters.py for the command)."""
