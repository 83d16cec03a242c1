"""attnplan."""
