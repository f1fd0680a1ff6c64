"""nbval runs the notebooks with the inline backend whatever MPLBACKEND the caller has set.

The stored outputs hold the inline figures (``image/png`` and the ``<Figure ...>`` text nbval compares);
with ``MPLBACKEND=Agg`` a kernel would produce none.  The kernels inherit the variable set here, which
pytest reads whenever it collects this folder (``pytest tests notebooks`` or ``pytest --nbval notebooks``).
"""

import os

os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
