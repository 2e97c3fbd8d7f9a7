"""One module per `flexsort` subcommand; each exposes `register(subparsers)`."""
