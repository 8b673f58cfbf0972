"""One module per CLI verb: ``configure(parser)`` adds arguments, ``run(args) -> int`` calls the library."""
