"""Registration of ``safeacc/CarFollowing-v0`` with gymnasium, without importing it early.

``import safeacc`` must stay light (no gymnasium), so it calls :func:`when_gymnasium`:

* gymnasium already imported: the environment is registered at once;
* otherwise a one-shot import hook (:class:`_AfterGymnasium`, on ``sys.meta_path``)
  registers it right after gymnasium's own import finishes, whenever that happens;
  until then nothing of gymnasium is loaded.

So ``import safeacc`` and ``import gymnasium``, in either order, then
``gymnasium.make("safeacc/CarFollowing-v0")`` work; so does gymnasium's ``module:id``
form ``gymnasium.make("safeacc.learn.env:safeacc/CarFollowing-v0")`` alone.  The entry
point ``[project.entry-points."gymnasium.envs"] safeacc`` names :func:`register`, for the
gymnasium releases (0.26-0.29) and the tools that load environment plugins from entry
points; gymnasium 1.0 dropped that plugin loading, so with the 1.x this package
requires it is metadata only.

The registration also names the vector environment on the batched simulator,
:class:`safeacc.learn.vec_env.CarFollowingVecEnv` (:data:`VECTOR_ENTRY_POINT`), so
``gymnasium.make_vec(ENV_ID, num_envs=n)`` builds it (gymnasium's default
``vectorization_mode`` when a vector entry point exists; ``vectorization_mode="sync"`` or
``"async"`` still give gymnasium's own ``SyncVectorEnv`` / ``AsyncVectorEnv`` over the
single environment).
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from importlib.machinery import ModuleSpec

ENV_ID = "safeacc/CarFollowing-v0"
ENTRY_POINT = "safeacc.learn.env:CarFollowingEnv"
VECTOR_ENTRY_POINT = "safeacc.learn.vec_env:CarFollowingVecEnv"


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium once (importing gymnasium)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point=ENTRY_POINT,
            vector_entry_point=VECTOR_ENTRY_POINT,
            disable_env_checker=False,
        )


class _AfterGymnasium:
    """A meta path finder (``importlib.abc.MetaPathFinder``'s protocol; that module is
    not imported, it costs 20 ms): finds gymnasium's spec as usual and calls
    :func:`register` after gymnasium's module ran."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot; the search below must not find us again
        spec = importlib.util.find_spec(fullname)
        loader = spec.loader if spec is not None else None
        if spec is None or loader is None or not hasattr(loader, "exec_module"):
            return spec
        run = loader.exec_module

        def exec_module(module: ModuleType) -> None:
            run(module)
            register()

        loader.exec_module = exec_module  # type: ignore[method-assign]
        return spec


def when_gymnasium() -> None:
    """Register now if gymnasium is imported, else right after it is (module docstring)."""
    if "gymnasium" in sys.modules:
        register()
    elif importlib.util.find_spec("gymnasium") is not None and not any(
        isinstance(f, _AfterGymnasium) for f in sys.meta_path
    ):
        sys.meta_path.insert(0, _AfterGymnasium())
