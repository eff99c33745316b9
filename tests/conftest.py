"""Shared test configuration. Service fixtures (SQLite and PostgreSQL) live in tests/service."""
