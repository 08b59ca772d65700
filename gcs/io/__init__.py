"""gcs/io."""
