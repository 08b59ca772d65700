"""gcs/estimation."""
