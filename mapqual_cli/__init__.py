"""mapqual_cli: the `mapqual` command line (one thin module per subcommand group)."""

# Every command carries these itself (not only through the group), so `-h` works and the
# help text is the same however a command is invoked (from `mapqual`, or directly as a
# click command in tests and scripts; click caches a command's help option).
CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
