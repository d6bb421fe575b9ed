"""``python -m rfc.native.build``: build (or find in the cache) the native library; always exits 0.

The code is in rfc/native/_build.py (so that ``-m`` does not run a module the package has
already imported)."""

import sys

from rfc.native._build import main

if __name__ == "__main__":
    sys.exit(main())
