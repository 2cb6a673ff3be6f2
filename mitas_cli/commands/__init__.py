"""One module per ``mitas`` subcommand; each has ``register(app)``."""
