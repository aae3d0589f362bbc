"""marscoax: sitl package."""
