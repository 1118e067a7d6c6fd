"""The ``priorlens`` subcommands, one module each (or a few that belong together): every
subcommand's parser and its runner side by side. :data:`COMMANDS` is their order in ``--help``."""

from inspector.commands import backbone, detector, export, importer, info, inspect, mine, report, synth

COMMANDS = (synth, importer, info, inspect, backbone, detector, mine, export, report)
