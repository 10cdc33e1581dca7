"""Limits every layer must agree on."""

from __future__ import annotations

MAX_BATCH_READINGS = 10_000
"""Most readings in one ingest batch (HTTP body, adapter flush) [-]"""
MAX_ID = 2**31 - 1
"""Largest row id (PostgreSQL ``integer``): bigger ids are refused before a query runs"""
