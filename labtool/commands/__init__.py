"""One module per `labtool` subcommand, each with `register(subparsers)`.

The top of labtool, thin so that the CLI and the app share one core: a command parses, calls
the core and prints. May import every labtool package, `drivers` and `protocols`; only
`labtool.cli` imports it. Never imports Textual itself: `tui` reaches the app through
`labtool.tui` when it opens, so that every other command starts without a terminal library.
"""
