"""`mujoco.mjx`, imported without its optional-backend probe output.

mujoco-mjx 3.17 prints "Failed to import warp" to stdout when the optional Warp backend is not
installed (we use the JAX backend). That line would corrupt machine-readable output such as
`pounce sim info --json`, so the import swallows stdout once; errors still raise. brax imports
mujoco.mjx too, so brax's running statistics come through here.
"""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
    from brax.training.acme import running_statistics  # noqa: F401
    from mujoco import mjx  # noqa: F401
    from mujoco.mjx._src import support  # noqa: F401  (contact_force_dim)
