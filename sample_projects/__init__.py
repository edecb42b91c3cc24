"""sample_projects package."""
