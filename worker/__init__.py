"""SuctionBoard worker: Celery tasks that validate, score (one task per scene) and aggregate submissions.

The SQL database (``server.models``) is the single source of truth for states and results; the
broker only carries work. Every task is idempotent: results are upserts keyed by the UNIQUE
constraints, and every task first checks the submission's status and run.
"""
