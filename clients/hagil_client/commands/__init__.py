"""The `hagil client` subcommands, one module per group; each module has ``register(command)``.

``command(name, func, help)`` (from ``hagil_client.cli``) adds a subcommand with the options every
command shares and returns its parser; ``func(client, args)`` returns the exit code. A new group of
commands is a new module here, named in ``hagil_client.cli.COMMAND_MODULES``.
"""
