"""The project's own body, garments and motions, generated from code (see `python -m pb4u.assets --help`)."""
