"""The built-in effects; importing this package registers them (effects.base.REGISTRY)."""

import importlib
import pkgutil

for _m in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_m.name}")
