"""A plugin package whose adapter module fails to import (semal_broken_plugin.field)."""
