"""Alembic migrations: the only way PlugWatch's tables come to exist (``plugwatch db upgrade``)."""
