"""The verification cases, one module per subject; importing this package registers them all."""
from . import energy  # noqa: F401
from . import conservation  # noqa: F401
from . import oscillators  # noqa: F401
from . import fracture  # noqa: F401
from . import neighbours  # noqa: F401
from . import timestep  # noqa: F401
from . import builders  # noqa: F401
from . import stress  # noqa: F401
