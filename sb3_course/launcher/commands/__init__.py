"""
The ``sb3-course`` subcommands: the zoo's own (:mod:`~sb3_course.launcher.commands.zoo_commands`) and one module per
command we add, holding its argparse code, its one-line ``HELP`` and ``run(prog, argv)``. A module imports only the
standard library and light launcher modules at the top, the rest (torch, the zoo, our algorithms) inside ``run``
after its arguments are parsed: ``sb3-course COMMAND --help`` then imports neither torch nor the zoo.
"""
