"""The dominance classifier (METHOD.md section 4) and its evaluation protocol."""
