"""Offscreen renderers shared by the envs of one scene, so that a rollout wave of 32 envs builds one GL
context per scene instead of 32.

A `mujoco.Renderer`'s context holds only what a scene's XML fixes: meshes, textures, which texture each
material uses, fog and the offscreen buffer. Everything an env changes per episode (poses, geom colours and
materials, material colours, lights, camera placement) is read from the env's own model and data at each
frame (`render`). Building a renderer took 0.09 s for a tabletop scene and 0.4 s for a Meta-World one, most
of an env's construction; frames are byte-identical to those of a renderer of the env's own (tests/test_render.py).
"""

from __future__ import annotations

import atexit
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable

import mujoco
import numpy as np

MAX_SCENES = 16   # renderers kept per thread; the least recently used one is closed beyond that
_local = threading.local()   # a GL context is current in one thread: each thread keeps its own renderers
_caches: list[OrderedDict] = []   # every thread's, closed at exit before mujoco's EGL display goes


def shared_renderer(scene: Hashable, model: mujoco.MjModel, size: int,
                    setup: Callable[[mujoco.Renderer], None] | None = None) -> mujoco.Renderer:
    """This thread's renderer for `scene` (a key naming the XML the model was built from, and the size),
    built from `model` and passed to `setup` the first time."""
    if not hasattr(_local, "renderers"):
        _local.renderers = OrderedDict()
        _caches.append(_local.renderers)
    renderers = _local.renderers
    key = (scene, size)
    if key in renderers:
        renderers.move_to_end(key)
        return renderers[key]
    renderer = mujoco.Renderer(model, size, size)
    if len(_caches) == 1 and not renderers:   # after the first GL context: mujoco.egl's exit handler exists now
        atexit.register(_close_all)           # and ours, registered after it, runs before it
    if setup is not None:
        setup(renderer)
    renderers[key] = renderer
    while len(renderers) > MAX_SCENES:
        renderers.popitem(last=False)[1].close()
    return renderer


def render(renderer: mujoco.Renderer, model: mujoco.MjModel, data: mujoco.MjData, camera: str) -> np.ndarray:
    """A frame of `data` from `camera`, as `renderer.update_scene(data, camera); renderer.render()` would give
    with a renderer built from `model` itself."""
    view = mujoco.MjvCamera()
    view.type = mujoco.mjtCamera.mjCAMERA_FIXED
    view.fixedcamid = model.camera(camera).id
    mujoco.mjv_updateScene(model, data, _OPTION, None, view, mujoco.mjtCatBit.mjCAT_ALL, renderer.scene)
    return renderer.render()


_OPTION = mujoco.MjvOption()   # the defaults, as mujoco.Renderer's own


def _close_all() -> None:
    for renderers in _caches:
        while renderers:
            renderers.popitem()[1].close()
