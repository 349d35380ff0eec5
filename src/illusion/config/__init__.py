"""Configuration: scenario files, their schema and validation."""
