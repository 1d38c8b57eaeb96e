"""The core every backend builds on: the API, the episode schema and the shared helpers."""
