"""gcs/cli."""
