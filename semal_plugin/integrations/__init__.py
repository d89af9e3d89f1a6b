"""semal-plugin inside other tools: `nerfstudio` (the [nerfstudio] extra; docs/nerfstudio.md)."""
