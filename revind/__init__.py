"""The ``revind`` command: the entry point over the subcommands of datatools, labelers and planner."""
