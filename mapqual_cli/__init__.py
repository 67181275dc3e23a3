"""mapqual_cli: the `mapqual` command line (one thin module per subcommand group)."""
