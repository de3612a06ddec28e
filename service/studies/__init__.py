"""Use cases of studies: sign-up, answers, completion, study setup and stimulus import.

Each function takes a session and plain values, flushes (never commits: the caller's unit of
work commits once), and raises ``service.errors`` types for expected failures.
"""
