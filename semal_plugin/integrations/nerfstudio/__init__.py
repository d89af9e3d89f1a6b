"""semal-plugin and nerfstudio, both ways (the [nerfstudio] extra; docs/nerfstudio.md).

- `field`: the `nerfstudio` adapter, nerfstudio's semantic-nerfw trained and scored in our loop
  (docs/nerfstudio.md#nerfstudios-field-in-our-loop, #a-field-trained-with-ns-train).
- `dataparser`: the `semal-data` dataparser, our scenes in `ns-train`
  (docs/nerfstudio.md#our-scenes-in-ns-train).
- `frame`: what both share: the scene's frame in nerfstudio's box, OpenGL cameras, the extra
  `unlabelled` class, the class colours.
- `loading`: building nerfstudio's model, and reading ns-train outputs as its eval_setup does.
- `model`: the adapter's model class, semantic-nerfw with sized proposal networks, built without LPIPS.
- `lpips`: LPIPS left out (its weights would be downloaded).
- `method`: the presets as ns-train methods, `semal-nerf[-fast|-tiny]`
  (docs/nerfstudio.md#ns-train-semal-nerf).

The modules import one another in that order only (method -> field, dataparser; field -> loading
-> model, frame, lpips; model -> lpips; dataparser -> frame). `model`, `method` and `dataparser` import nerfstudio when they are imported; the
others only inside the functions that need it, so the adapter is listed, and says what to install,
without nerfstudio. The first path semal_plugin.nerfstudio_plugin re-exports the dataparser and model classes: the
model configs stored in checkpoints and ns-train outputs name them.
"""
