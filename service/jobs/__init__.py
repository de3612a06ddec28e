"""Background jobs and their job rows."""
