"""Limits every layer must agree on."""

from __future__ import annotations

MAX_BATCH_READINGS = 10_000
"""Most readings in one ingest batch (HTTP body, adapter flush) [-]"""
MAX_ID = 2**31 - 1
"""Largest row id (PostgreSQL ``integer``): bigger ids are refused before a query runs"""
FUTURE_TOLERANCE_S = 300.0
"""How far ahead of the clock a reading's time may be: the service's default, and what an
adapter counts as ``bad_timestamp`` before sending [s]"""
