"""The control-room REST API (FastAPI), versioned under /v1."""
