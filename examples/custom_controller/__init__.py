"""A feel controller of a user's own, outside the library: see ``README.md`` here."""
