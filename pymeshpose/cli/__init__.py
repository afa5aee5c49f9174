"""Command-line interface: ``pymeshpose <command> [options]``; each command is a module with ``main(argv)``."""
