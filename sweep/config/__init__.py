"""sweep.config: the TOML config (SPEC section 4), validated; the lowest layer of sweep.

Owns the schema sections, the error messages (one line: key, value, what is allowed, the
closest key of a typo), reading TOML text and files with ``--set`` overrides, the TOML writer
and the config reference (docs/CONFIG.md). May import: kernels (its registries: laws, gains,
models, metrics, Table 2) and nothing else of sweep.
"""

from .cluster import DIRECTIVE_PREFIX, SCHEDULER_ADDRESS, ClusterSection
from .dims import (
    DEFAULT_LAW,
    INITIAL_DIMS,
    LEGACY_CORE_DIMS,
    REALISM_DIMS,
    core_dims,
    dim_attrs,
    extra_dims,
    law_dims,
    spread_dims,
)
from .errors import REFERENCE, ConfigError, closest, toml_text, with_reference
from .fields import RANGE_KEYS, StrictSection, field_rule, is_range_table, key
from .grid import GridSection, RangeSpec, check_grid_entry, grid_values
from .loading import apply_overrides, load_config, parse_override, read_config_data, set_key
from .plausible import NEGATIVE_SHARE, TYPICAL, Typical, plausibility_warnings, typical_keys
from .reference import effective_toml, reference_markdown
from .sampling import SamplingSection
from .schema import NON_RESULT_KEYS, Config, config_from_dict, result_settings
from .sections import (
    COMPARED_KINDS,
    MAX_WORKERS,
    MULTIFIDELITY,
    MULTIFIDELITY_KINDS,
    ControlSection,
    IntegratorSection,
    LimitsSection,
    ModelSection,
    MultifidelitySection,
    RunSection,
    SimulateSection,
    SuccessSection,
    model_kinds,
)
from .shock import NORMS as SHOCK_NORMS
from .shock import ShockSection
from .studies import (
    DAQ_PERIOD,
    DEFAULT_SEED,
    ENCODER_STEP,
    MAX_SAMPLES,
    VELOCITY_FILTER,
    RealismSection,
    Spread,
    UncertaintySection,
    daq_period_of,
    describe_studies,
    has_realism,
    realism_of,
    samples_of,
    seed_of,
    study_dims,
)
from .thresholds import THRESHOLD_RTOL, threshold_warnings
from .units import units_tex, units_text

__all__ = [
    "COMPARED_KINDS",
    "DAQ_PERIOD",
    "DEFAULT_LAW",
    "DEFAULT_SEED",
    "DIRECTIVE_PREFIX",
    "ENCODER_STEP",
    "INITIAL_DIMS",
    "LEGACY_CORE_DIMS",
    "MAX_SAMPLES",
    "MAX_WORKERS",
    "MULTIFIDELITY",
    "MULTIFIDELITY_KINDS",
    "NEGATIVE_SHARE",
    "NON_RESULT_KEYS",
    "RANGE_KEYS",
    "REALISM_DIMS",
    "REFERENCE",
    "SCHEDULER_ADDRESS",
    "SHOCK_NORMS",
    "THRESHOLD_RTOL",
    "TYPICAL",
    "VELOCITY_FILTER",
    "ClusterSection",
    "Config",
    "ConfigError",
    "ControlSection",
    "GridSection",
    "IntegratorSection",
    "LimitsSection",
    "ModelSection",
    "MultifidelitySection",
    "RangeSpec",
    "RealismSection",
    "RunSection",
    "SamplingSection",
    "ShockSection",
    "SimulateSection",
    "Spread",
    "StrictSection",
    "SuccessSection",
    "Typical",
    "UncertaintySection",
    "apply_overrides",
    "check_grid_entry",
    "closest",
    "config_from_dict",
    "core_dims",
    "daq_period_of",
    "describe_studies",
    "dim_attrs",
    "effective_toml",
    "extra_dims",
    "field_rule",
    "grid_values",
    "has_realism",
    "is_range_table",
    "key",
    "law_dims",
    "load_config",
    "model_kinds",
    "parse_override",
    "plausibility_warnings",
    "read_config_data",
    "realism_of",
    "reference_markdown",
    "result_settings",
    "samples_of",
    "seed_of",
    "set_key",
    "spread_dims",
    "study_dims",
    "threshold_warnings",
    "toml_text",
    "typical_keys",
    "units_tex",
    "units_text",
    "with_reference",
]
