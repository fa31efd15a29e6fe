"""Tests of ``env_server``."""
