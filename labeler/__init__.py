"""labeler package."""
