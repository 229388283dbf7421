"""A disk cache of precomputed tables, keyed by what determines them.

The key hashes the parameters, the table sizes, the number of orders, the table format version
and the source of the kernels (so a code change never serves stale tables). Entries are written
atomically (a Ctrl-C leaves nothing half-written), carry a checksum, and are verified on load:
a corrupt or mismatching entry is reported, deleted and rebuilt, never used.

Location: $ATMOS_WARP_CACHE, else ~/.cache/atmos-warp/tables.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

from .errors import InputFileError
from .parameters import AtmosphereParameters
from .precompute import ProgressCallback, precompute_tables
from .tables import TABLES_FORMAT_VERSION, AtmosphereTables, TableSizes, check_integration_accuracy, table_sizes


def cache_folder() -> Path:
    configured = os.environ.get("ATMOS_WARP_CACHE")
    return Path(configured).expanduser() if configured else Path.home() / ".cache" / "atmos-warp" / "tables"


@lru_cache(maxsize=1)
def kernel_source_hash() -> str:
    digest = hashlib.sha256()
    package = Path(__file__).parent
    # precompute.py chooses the stages and reference.py defines the density's direction grid.
    for path in [*sorted((package / "kernels").glob("*.py")), package / "precompute.py", package / "reference.py"]:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_key(parameters: AtmosphereParameters, sizes: TableSizes, orders: int) -> str:
    description = {
        "parameters": parameters.to_dict(),
        "sizes": sizes.to_dict(),
        "orders": orders,
        "format": TABLES_FORMAT_VERSION,
        "kernels": kernel_source_hash(),
    }
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()[:32]


def cached_tables(
    parameters: AtmosphereParameters,
    sizes: str | TableSizes = "bruneton",
    orders: int = 4,
    progress: ProgressCallback | None = None,
    folder: Path | None = None,
) -> AtmosphereTables:
    """The tables from the cache, or computed (and stored) if absent, stale or corrupt.

    An atmosphere too dense for the sizes' integrals is refused first (ParameterError), whether
    or not its tables are cached; an entry that fails its checks on load is rebuilt.
    """
    sizes = table_sizes(sizes)
    check_integration_accuracy(parameters, sizes)
    say = progress or (lambda message: None)
    folder = folder or cache_folder()
    path = folder / f"{cache_key(parameters, sizes, orders)}.npz"
    if path.exists():
        try:
            tables = AtmosphereTables.load(path)
            if tables.parameters == parameters and tables.sizes == sizes and tables.orders == orders:
                say(f"tables from the cache: {path}")
                return tables
            say(f"cache entry {path} does not match its key; rebuilding it")
        except InputFileError as error:
            say(f"cache entry unusable ({error}); rebuilding it")
        path.unlink(missing_ok=True)
    tables = precompute_tables(parameters, sizes, orders, progress=progress)
    try:
        tables.save(path)
        say(f"tables cached in {path}")
    except (OSError, InputFileError) as error:  # a read-only cache must not stop the work
        say(f"tables not cached ({error})")
    return tables
