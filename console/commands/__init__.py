"""One module per CLI subcommand; see `console.cli`."""
