"""marscoax: gcs_tools package."""
