"""animator package."""
