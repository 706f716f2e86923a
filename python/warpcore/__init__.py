"""warpcore: deterministic CPU reference of sfmdepth's image formation and losses."""
from . import _native  # noqa: F401
