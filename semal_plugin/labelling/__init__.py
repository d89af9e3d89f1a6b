"""A person in the loop: `semal-plugin label` serves a local page for the regions of one labelling
step (server, page/), every change saved at once into the run directory (store); `label export` /
`label import` move the same labels through PNG files for other tools (transfer). The loop reads
them through semal_plugin.loop.oracle.PersonOracle (docs/labelling.md#the-labelling-page)."""
