"""gcs/planning."""
