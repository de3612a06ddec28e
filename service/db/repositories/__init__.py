"""Repositories: every select() of the application lives in these modules."""
