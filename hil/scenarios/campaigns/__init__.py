"""The shipped campaign matrices (TOML), found by name: ``escooter-sil campaign drop_sweep``."""
