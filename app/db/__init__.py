"""Data layer: SQLAlchemy 2 models, engine and sessions, repositories, the job queue."""
