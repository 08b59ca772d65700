"""gcs/mission."""
