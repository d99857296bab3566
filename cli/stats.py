"""`d2c stats compare`: Welch t-test and Hedges' g of two samples (e.g. per-seed scores)."""

from __future__ import annotations

from cli.args import print_json
from cli.main import UsageError


def register(subparsers) -> None:
    p = subparsers.add_parser("stats", help="statistics on per-seed results")
    sub = p.add_subparsers(dest="stats_command", required=True, parser_class=type(p))
    c = sub.add_parser("compare", help="two-sided Welch t-test and Hedges' g of samples A and B")
    c.add_argument("--a", required=True, help="comma-separated values, e.g. 3.08,3.42,3.03")
    c.add_argument("--b", required=True, help="comma-separated values")
    c.add_argument("--json", action="store_true")
    c.set_defaults(handler=run_compare)


def _values(text: str, flag: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    if len(values) < 2:
        raise UsageError(f"{flag} needs at least 2 values, got {len(values)}")
    return values


def run_compare(args) -> int:
    from services.orchestrator.analysis.statistics import compare

    try:
        result = compare(_values(args.a, "--a"), _values(args.b, "--b"))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print_json({"p": result.p, "hedges_g": result.hedges_g, "mean_a": result.mean_a, "mean_b": result.mean_b,
                    "t": result.t, "df": result.df, "n_a": result.n_a, "n_b": result.n_b})
    else:
        def f(x):
            return "undefined" if x is None else f"{x:.4g}"

        print(f"mean A = {result.mean_a:.4g} (n={result.n_a}), mean B = {result.mean_b:.4g} (n={result.n_b})")
        print(f"Welch t = {f(result.t)}, df = {f(result.df)}, two-sided p = {f(result.p)}; Hedges' g = "
              f"{f(result.hedges_g)}")
    return 0
