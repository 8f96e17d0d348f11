"""Generated gRPC stubs of ffhflow/v1/grasp.proto (regenerate: clients/python/tools/generate_stubs.sh)."""
