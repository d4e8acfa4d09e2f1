"""Generated gRPC stubs of driveline.v1 (see py_env/tools/gen_proto.py)."""
