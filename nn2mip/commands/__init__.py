"""Subcommands of the nn2mip CLI, one module each."""
