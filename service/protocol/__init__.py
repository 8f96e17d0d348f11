"""The protocol layer: one data plane (``dataplane.py``) under two thin transports, REST
(``rest/``) and gRPC (``grpc/``), which never import each other."""
