"""The gRPC transport: ``ffhflow.v1.GraspService`` plus grpc.health.v1 and reflection.
Never imports the REST transport."""
