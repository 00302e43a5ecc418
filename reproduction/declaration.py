"""What the reproduction offers trackd, read without importing it: the ``trackd reproduce``
subcommand, whose module (:mod:`trackd_reproduction.command`) is imported only when it is the
command invoked, so no other ``trackd`` command, and no daemon, ever loads the reproduction."""

from trackd.plugin_declaration import CommandDeclaration, PluginDeclaration

HELP = "record demos, trim and merge, train, transfer, evaluate, ablate; write results.md"

plugin = PluginDeclaration(commands=(
    CommandDeclaration("reproduce", HELP, "trackd_reproduction.command:add_arguments", "trackd_reproduction.command:run"),
))
