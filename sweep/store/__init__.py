"""sweep.store: the sweep store (SPEC section 6), a zarr v3 group that ``xarray.open_zarr``
reads, and everything that touches its files.

Owns the grid and its chunks (one chunk = one zarr chunk = one task), the layout of a
product's variables, the template written once and atomically, fenced chunk commits
(``fencing``: staged, committed under the commit lock only if the run still owns the store,
data first and ``done`` last), the writer lock, verification and repair of damaged chunks
(``integrity``), annotations replaced as one unit (``swap``: staged beside the old ones,
swapped in by one rename of the root metadata), the provenance attributes, atomic file
writes. May import: sweep.config and kernels (records only; never JAX).

Layout: one array per coordinate (float64, ``units``/``long_name``), one per variable of the
product's ``Layout`` and a ``done`` uint8 mask, all with the grid's dimensions and chunks.
Every chunk is Blosc-compressed and ends with a CRC32C checksum, so a truncated or altered
chunk file fails to decode instead of reading as other numbers; chunk files lie flat in their
variable's folder (``t_stop/c.0.1.2.0.0``); an annotation's switch between flat and nested keys
(``certified/c/0/1/2/0/0``) with each replacement (``swap``). The manifest (``manifest``,
``.sweep.manifest/``) binds each chunk file to its place (a sha256 keyed by variable and
chunk, written by the commit) and every document and coordinate to its copy (written with the
template).
"""

from .chunks import encode_metrics, write_chunk
from .dataset import dims_text, open_store, parse_sel
from .digests import INTEGRITY_ATTR, MANIFEST_NAME, bound_required
from .fencing import (
    EPOCH_NAME,
    STAGING_NAME,
    StoreFenced,
    UnsafeStore,
    check_store_entries,
    chunk_file,
    clear_staging,
    commit_lock,
    fsync_dir,
    fsync_file,
    fsync_tree,
    key_separator,
    new_epoch,
    read_epoch,
    update_root_attrs,
    write_chunk_fenced,
)
from .files import atomic_write, quiet_zarr, remove_path
from .grid import Grid, check_region
from .inspect import (
    StoreInfo,
    annotation_variables,
    check_config,
    check_layout,
    chunks_done,
    inspect_store,
    open_group,
    read_chunks,
    read_done,
    store_t_end,
)
from .integrity import (
    ChunkCheck,
    Verification,
    apply_repair,
    describe,
    quick_check,
    verify_store,
)
from .layout import (
    ANNOTATIONS,
    DONE,
    DONE_ATTRS,
    SAMPLE,
    SAMPLE_ATTRS,
    Layout,
    StoreVar,
    variables,
    verified_variables,
)
from .lock import LOCK_NAME, StoreBusy, StoreLock
from .manifest import (
    METADATA_FILE,
    MetadataCheck,
    StoreDamaged,
    check_metadata,
    config_of,
    refresh_metadata,
    restore_metadata,
    write_metadata,
)
from .provenance import (
    CONVENTIONS,
    attributes,
    command_line,
    relative_path,
    software_attrs,
    software_version,
)
from .swap import (
    annotation_leftovers,
    install_annotations,
    new_separators,
    root_metadata,
    settle_annotations,
)
from .template import (
    FLAT_KEYS,
    HIDDEN,
    add_variables,
    clear_store,
    compressors,
    create_new_store,
    create_store,
    encodings,
    global_attrs,
    install_template,
    remove_partials,
    remove_stale_temps,
    set_attributes,
    temp_sibling,
    template_dataset,
    write_template,
)

__all__ = [
    "ANNOTATIONS",
    "CONVENTIONS",
    "DONE",
    "DONE_ATTRS",
    "EPOCH_NAME",
    "FLAT_KEYS",
    "HIDDEN",
    "INTEGRITY_ATTR",
    "LOCK_NAME",
    "MANIFEST_NAME",
    "METADATA_FILE",
    "SAMPLE",
    "SAMPLE_ATTRS",
    "STAGING_NAME",
    "ChunkCheck",
    "Grid",
    "Layout",
    "MetadataCheck",
    "StoreBusy",
    "StoreDamaged",
    "StoreFenced",
    "StoreInfo",
    "StoreLock",
    "StoreVar",
    "UnsafeStore",
    "Verification",
    "add_variables",
    "annotation_leftovers",
    "annotation_variables",
    "apply_repair",
    "atomic_write",
    "attributes",
    "bound_required",
    "check_config",
    "check_layout",
    "check_metadata",
    "check_region",
    "check_store_entries",
    "chunk_file",
    "chunks_done",
    "clear_staging",
    "clear_store",
    "command_line",
    "commit_lock",
    "compressors",
    "config_of",
    "create_new_store",
    "create_store",
    "describe",
    "dims_text",
    "encode_metrics",
    "encodings",
    "fsync_dir",
    "fsync_file",
    "fsync_tree",
    "global_attrs",
    "inspect_store",
    "install_annotations",
    "install_template",
    "key_separator",
    "new_epoch",
    "new_separators",
    "open_group",
    "open_store",
    "parse_sel",
    "quick_check",
    "quiet_zarr",
    "read_chunks",
    "read_done",
    "read_epoch",
    "refresh_metadata",
    "relative_path",
    "remove_partials",
    "remove_path",
    "remove_stale_temps",
    "restore_metadata",
    "root_metadata",
    "set_attributes",
    "settle_annotations",
    "software_attrs",
    "software_version",
    "store_t_end",
    "temp_sibling",
    "template_dataset",
    "update_root_attrs",
    "variables",
    "verified_variables",
    "verify_store",
    "write_chunk",
    "write_chunk_fenced",
    "write_metadata",
    "write_template",
]
