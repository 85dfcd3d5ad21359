"""The shipped scenarios (TOML), found by name: ``escooter-sil run --scenario push_recovery``."""
