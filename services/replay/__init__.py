"""The replay service (ReplayServer) and its client (ReplayClient); see proto/README.md."""
