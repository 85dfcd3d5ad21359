"""``escooter-sil`` command line: one module per subcommand (cantools style)."""
