"""`sweep config CONFIG`: the effective config; `sweep config --reference`: docs/CONFIG.md."""

from __future__ import annotations

import argparse

from . import Command, register_command, warn_implausible


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", help="TOML config (omit with --reference)")
    p.add_argument(
        "--reference",
        action="store_true",
        help="print the config reference (docs/CONFIG.md: every key, type, default, units, "
        "allowed range and the control laws) instead",
    )


def handle(args: argparse.Namespace) -> int:
    from ..config import ConfigError, config_from_dict, read_config_data

    if args.reference:
        if args.config is not None or args.overrides:
            raise ConfigError(
                "--reference takes no CONFIG and no --set: it prints the reference of every key"
            )
        from ..config import reference_markdown

        print(reference_markdown(), end="")
        return 0
    if args.config is None:
        raise ConfigError("CONFIG is missing: give a TOML config, or --reference")
    from ..config import effective_toml

    data = read_config_data(args.config, args.overrides)
    cfg = config_from_dict(data)
    warn_implausible(cfg)
    print(effective_toml(cfg, data, source=args.config), end="")
    return 0


register_command(
    Command(
        "config",
        "print the effective config (defaults filled in) or, with --reference, every key",
        arguments,
        handle,
    )
)
