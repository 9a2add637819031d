"""One module per command; `bevmod_cli.main` is the table that registers them."""
