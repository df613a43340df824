"""What every command shares: the one-line error (:class:`CLIError`, :class:`Parser`), the
help formatter, the checked argument types (:func:`number` and its named instances: each
error names the flag and the accepted range) and the output-path checks run before any work
(:func:`writable_dir`, :func:`writable_file`)."""

from __future__ import annotations

import argparse
import math
import os
import sys
import textwrap
from pathlib import Path


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Help with every option's default (unless its text already says it, or it has none)
    and epilogs (examples) kept as written."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default is None or action.default is False
                or action.default == argparse.SUPPRESS or not action.option_strings):
            return text
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one ``error: ...`` line naming the flag,
    exit status 2 (argparse's own form prints the whole usage first)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"error: {message} (see: {self.prog} --help)\n")


def number(kind=float, *, min=None, max=None, min_open=False, max_open=False, unit=""):
    """An argparse type: a finite ``kind`` (float or int) in [min, max] (``min_open``: > min,
    ``max_open``: < max); the error names the accepted range (argparse adds the flag)."""
    lo = "" if min is None else (f"> {min:g}" if min_open else f">= {min:g}")
    hi = "" if max is None else (f"< {max:g}" if max_open else f"<= {max:g}")
    if max == 2**63 - 1:
        hi = "< 2**63"
    want = " and ".join(x for x in (lo, hi) if x)
    what = "an integer" if kind is int else "a finite number"
    msg = f"must be {what}{' ' + want if want else ''}{' (' + unit + ')' if unit else ''}"

    def parse(text: str):
        try:
            v = int(text) if kind is int else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{msg}, got {text!r}") from None
        bad = (not math.isfinite(v) or (min is not None and (v <= min if min_open else v < min))
               or (max is not None and (v >= max if max_open else v > max)))
        if bad:
            raise argparse.ArgumentTypeError(f"{msg}, got {text!r}")
        return v

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


def writable_dir(flag: str, path) -> Path:
    """``path`` as a folder that exists (created here) and can be written; an error naming
    ``flag`` otherwise (:func:`polnlos_opt.bench.sweep.prepare_out_dir`). Called before any
    work, so a bad ``--out`` fails in the first second."""
    from ..bench.sweep import prepare_out_dir

    prepare_out_dir(path, flag)
    return Path(path)


def writable_file(flag: str, path) -> Path:
    """``path`` as a file whose folder exists (created here) and can be written; CLIError
    naming ``flag`` otherwise (a folder given for a file, an unwritable parent)."""
    out = Path(path)
    if out.is_dir():
        raise CLIError(f"{flag} {out}: is a folder, expected a file name")
    writable_dir(flag, out.parent if str(out.parent) else ".")
    if out.exists() and not os.access(out, os.W_OK):
        raise CLIError(f"{flag} {out}: the file exists and is not writable")
    return out


def grid_sizes(max_size: int | None = None):
    """An argparse type: comma-separated monitor grid sizes N, integers >= 2 (and at most
    ``max_size``)."""
    upto = f" and <= {max_size}" if max_size else ""

    def parse(text: str) -> list[int]:
        try:
            sizes = [int(t) for t in text.split(",") if t.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") \
                from None
        if not sizes or min(sizes) < 2 or (max_size and max(sizes) > max_size):
            raise argparse.ArgumentTypeError(f"sizes must be integers >= 2{upto}, got {text!r}")
        return sizes
    return parse


#: checked argument types shared by the commands (each error names the flag)
SEED = number(int, min=0, max=2**63 - 1)
NONNEG = number(float, min=0)
POSITIVE = number(float, min=0, min_open=True)
SECONDS = number(float, min=0, min_open=True, max=1e7, unit="s")
FRACTION = number(float, min=0, max=1)
BLACK_LEVEL = number(float, min=0, max=1, max_open=True)
COUNT = number(int, min=1)


class AliasAction(argparse.Action):
    """A documented alias: stores its value under the canonical flag's destination and says
    on stderr what it stands for (``--sampler X`` -> ``--backend X``)."""

    def __init__(self, option_strings, dest, canonical: str, const_map=None, **kw):
        self.canonical, self.const_map = canonical, const_map
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        if self.const_map is not None:  # a spelling of another flag's value
            dest, value = self.const_map[values]
        else:  # the same value (a flag without a value stores its const)
            dest, value = self.dest, self.const if self.nargs == 0 else values
        if value is not None:
            setattr(namespace, dest, value)
        given = option_string if self.nargs == 0 else f"{option_string} {values}"
        print(f"note: {given} stands for {self.canonical.format(value=value)}", file=sys.stderr)


def add_tier_arg(s, default: str, why: str = "") -> None:
    """``--tier``, the one accuracy tier of the verdict (problem.verdict.TIERS) of every
    command that judges an answer; ``why`` explains the command's default."""
    from ..problem.verdict import TIERS

    tiers = ", ".join(f"{k} 1e{round(math.log10(v))}" for k, v in TIERS.items())
    s.add_argument("--tier", choices=tuple(TIERS), default=default,
                   help=f"accuracy tier of the verdict (the answer's certified gap, or its gap "
                        f"to the certified reference, and its violation), which sets the exit "
                        f"status: {tiers} (default: {default}{why})")


def add_output_arg(s, what: str) -> None:
    """``--output FILE`` of a command whose output is one file (``--out`` names a folder
    everywhere; here it is a documented alias of ``--output``)."""
    s.add_argument("--output", default=None, metavar="FILE", help=what + " (required)")
    s.add_argument("--out", dest="output", action=AliasAction, canonical="--output {value}",
                   metavar="FILE", help="alias of --output (every other command's --out is a "
                                        "folder)")


def output_of(args) -> str:
    """The ``--output`` file (CLIError when it was not given)."""
    if args.output is None:
        raise CLIError("--output: required (the file to write)")
    return args.output


def command(subparsers, name: str, summary: str, description: str, epilog: str, func, *,
            json_help: str = "one line of JSON on stdout"):
    """A command's parser: ``summary`` in ``polnlos --help``, ``description`` filled to 90
    columns, ``epilog`` (its examples) kept as written, ``func`` run on its arguments, and
    ``--json`` (every command prints one line of strict JSON with it, library output on
    stderr)."""
    s = subparsers.add_parser(name, help=summary, description=textwrap.fill(description, 90),
                              epilog=epilog)
    s.add_argument("--json", action="store_true", help=json_help)
    s.set_defaults(func=func, json_stdout=True)
    return s
