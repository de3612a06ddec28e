"""Study design and the balanced assignment policy: frozen dataclasses, seeded, pure."""
