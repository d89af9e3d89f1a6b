"""Importing this module fails, as an adapter does whose dependency is not installed."""

raise ImportError("semal_broken_plugin.field needs the 'tinycudann_that_is_not_installed' library")
