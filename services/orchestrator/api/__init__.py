"""The orchestrator's HTTP API (FastAPI) and the dashboard it serves (docs/api.md)."""
