"""Reward-code similarity: AST feature vectors of reward programs and their cosine similarity.

Follows the paper's appendix "Reward similarity metric": each program becomes a sparse term-frequency
vector over (i) the canonical signals it reads (aliases collapsed: `forward_reward`, `x_velocity`, `vx`
→ `forward`; pitch/roll/yaw/quaternion/upright → `orientation`, ...) and (ii) its shaping motifs
(`tanh`, `exp`, `clip`, squares, penalties, bonuses, ...). Features are those of the *returned reward
expression with every variable and helper inlined*, so they depend neither on variable names nor on how
the code is split into statements, and code that never reaches the reward (extra logging components)
does not count. Weights and constants do not count either: this is a coarse proxy for the structure of
the code, not for what it computes. The exact rules are in docs/analysis.md.

Pure: no I/O, no JAX (the optional `task` argument reads the task's observation layout).
"""

from __future__ import annotations

import ast
import math
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

from shared.python_source import parse_source
from shared.rewards.parse import dotted_path

ENTRY_POINT = "compute_reward"

# Canonical signals, first matching rule wins (rules run on the lower-cased metric key or observation
# field name). Order matters: `pitch_rate` is a rate before it is an orientation, `up_z` an orientation
# before a height, `foot_joint_velocities` a joint velocity before anything about feet.
_SIGNAL_RULES: tuple[tuple[str, re.Pattern[str]], ...] = tuple((name, re.compile(pattern)) for name, pattern in (
    ("angular_velocity", r"angular|_rate$|omega|gyro|ang_vel|spin"),
    ("joint_velocity", r"joint_vel|qvel|joint_speed"),
    ("joint_angle", r"joint_ang|qpos|joint_pos"),
    ("contact", r"contact|cfrc|touch|force"),
    ("health", r"health|alive|surviv"),
    ("forward", r"forward|x_vel|(^|_)vx($|_)|(^|_)fwd($|_)|speed|progress"),
    ("lateral", r"y_vel|(^|_)vy($|_)|lateral|sideways"),
    ("vertical_velocity", r"z_vel|(^|_)vz($|_)|vertical"),
    ("orientation", r"pitch|roll|yaw|quat|upright|up_z|heading|orient|tilt"),
    ("height", r"height|(^|_)z$|rootz"),
    ("control_cost", r"ctrl|control|energy|torque|effort|action"),
    ("smoothness", r"smooth|jerk"),
))
# A linear-velocity vector (an observation field): its components are forward, lateral, vertical.
_VELOCITY_VECTOR = re.compile(r"^(torso_|root_|body_)?(linear_|lin_)?vel(ocity)?$")
_VELOCITY_COMPONENTS = ("forward", "lateral", "vertical_velocity")

# Shaping motifs by called function (the last component of the dotted name: jp.tanh, jax.nn.relu, ...).
_CALL_MOTIFS: dict[str, str] = {
    "tanh": "tanh",
    "exp": "exp", "expm1": "exp", "exp2": "exp",
    "log": "log", "log1p": "log", "log2": "log", "log10": "log",
    "sigmoid": "sigmoid", "soft_sign": "sigmoid", "logistic": "sigmoid",
    "clip": "clip", "maximum": "clip", "minimum": "clip", "max": "clip", "min": "clip", "relu": "clip",
    "relu6": "clip", "softplus": "clip", "hard_tanh": "clip",
    "square": "square",
    "power": "power", "float_power": "power",
    "abs": "abs", "absolute": "abs", "fabs": "abs",
    "sqrt": "norm", "norm": "norm", "hypot": "norm",
    "where": "conditional", "select": "conditional", "cond": "conditional", "piecewise": "conditional",
    "sign": "conditional", "heaviside": "conditional",
    "sin": "trig", "cos": "trig", "tan": "trig", "arcsin": "trig", "arccos": "trig", "arctan": "trig",
    "arctan2": "trig",
}
# Functions linear in their arguments: a sum of terms stays a sum of terms through them.
_LINEAR_CALLS = frozenset({"sum", "mean", "array", "asarray", "stack", "concatenate", "hstack", "vstack", "values"})

_ACTION = "signal:_action"  # the current action; becomes control_cost unless differenced with prev_action
_PREV_ACTION = "signal:_prev_action"
_MAX_INLINE_DEPTH = 16


def canonical_signal(name: str, component: int | None = None) -> str:
    """The canonical signal of a metric key or observation field (component: index within a vector field).

    Unknown names keep their own (lower-cased) name, so they still match across programs.
    """
    key = name.lower()
    if _VELOCITY_VECTOR.match(key):
        return _VELOCITY_COMPONENTS[component] if component is not None and component < 3 else "forward"
    for signal, pattern in _SIGNAL_RULES:
        if pattern.search(key):
            return signal
    return key


@dataclass
class _Val:
    """What flows into one expression: feature counts, its additive terms, and what it is."""

    features: Counter[str] = field(default_factory=Counter)
    # Additive decomposition: one (sign, carries a signal) per term, signs pushed through +, -, constants.
    terms: tuple[tuple[int, bool], ...] = ()
    const: float | None = None
    kind: str | None = None  # "metrics" / "obs" for those arguments (subscripts read signals from them)

    @property
    def has_signal(self) -> bool:
        return any(k.startswith("signal:") and v > 0 for k, v in self.features.items())

    def as_terms(self) -> tuple[tuple[int, bool], ...]:
        return self.terms if self.terms else ((1, self.has_signal),)


def _single(features: Counter[str], sign: int = 1) -> _Val:
    v = _Val(features=features)
    v.terms = ((sign, v.has_signal),)
    return v


def _join(values: Sequence[_Val]) -> _Val:
    """Either of several values (branches, several returns): the feature-wise maximum."""
    if not values:
        return _Val()
    if len(values) == 1:
        return values[0]
    features: Counter[str] = Counter()
    for v in values:
        features |= v.features
    return _single(features)


def _sum_features(values: Iterable[_Val]) -> Counter[str]:
    out: Counter[str] = Counter()
    for v in values:
        out.update(v.features)
    return out


class _Evaluator:
    """Abstract interpretation of a reward program: every expression evaluates to a `_Val`."""

    def __init__(self, tree: ast.Module, obs_fields: Sequence[tuple[int, int, str]] | None):
        self.functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
        self.obs_fields = obs_fields
        self.globals: dict[str, _Val] = {}
        self.stack: list[str] = []  # functions being inlined, innermost last
        for node in tree.body:  # top-level constants (W_FORWARD = 2.0) and aliases
            if isinstance(node, ast.Assign | ast.AnnAssign) and node.value is not None:
                self._assign(node.targets if isinstance(node, ast.Assign) else [node.target], node.value,
                             self.globals)

    # ---- functions ---------------------------------------------------------------------------
    def call_function(self, fdef: ast.FunctionDef, args: Sequence[_Val], keywords: Mapping[str, _Val]) -> _Val:
        if fdef.name in self.stack or len(self.stack) >= _MAX_INLINE_DEPTH:
            # Recursion (the checker rejects it; read it anyway): stop inlining, keep what the arguments carry.
            return _single(_sum_features([*args, *keywords.values()]))
        env = dict(self.globals)
        params = [a.arg for a in [*fdef.args.posonlyargs, *fdef.args.args]]
        defaults = fdef.args.defaults
        for i, name in enumerate(params):
            if i < len(args):
                env[name] = args[i]
            elif name in keywords:
                env[name] = keywords[name]
            elif i >= len(params) - len(defaults):
                env[name] = self.expr(defaults[i - (len(params) - len(defaults))], env)
            else:
                env[name] = _Val()
        self.stack.append(fdef.name)
        try:
            returns: list[_Val] = []
            self.block(fdef.body, env, returns)
        finally:
            self.stack.pop()
        return _join(returns)

    # ---- statements --------------------------------------------------------------------------
    def block(self, body: Sequence[ast.stmt], env: dict[str, _Val], returns: list[_Val]) -> None:
        for stmt in body:
            self.stmt(stmt, env, returns)

    def stmt(self, node: ast.stmt, env: dict[str, _Val], returns: list[_Val]) -> None:
        if isinstance(node, ast.Assign):
            self._assign(node.targets, node.value, env)
        elif isinstance(node, ast.AnnAssign):
            if node.value is not None:
                self._assign([node.target], node.value, env)
        elif isinstance(node, ast.AugAssign):
            current = self.expr(node.target, env)
            self._bind(node.target, self._binop(node.op, current, self.expr(node.value, env), node.target,
                                                node.value), env)
        elif isinstance(node, ast.Return):
            value = node.value
            if isinstance(value, ast.Tuple) and value.elts:  # `return reward, reward_components`
                value = value.elts[0]
            returns.append(self.expr(value, env) if value is not None else _Val())
        elif isinstance(node, ast.If):
            test = self.expr(node.test, env)
            branches = []
            for body in (node.body, node.orelse):
                branch_env = dict(env)
                self.block(body, branch_env, returns)
                branches.append(branch_env)
            for name in set(branches[0]) | set(branches[1]):
                options = [b[name] for b in branches if name in b]
                if all(o is options[0] for o in options) and len(options) == 2:
                    env[name] = options[0]
                else:
                    joined = _join(options)
                    joined.features = joined.features + test.features + Counter({"motif:conditional": 1})
                    env[name] = _single(joined.features)
        elif isinstance(node, ast.For):
            self._bind(node.target, self.expr(node.iter, env), env)
            self.block(node.body, env, returns)  # once: a loop is structure, not repetition
            self.block(node.orelse, env, returns)
        elif isinstance(node, ast.While | ast.With | ast.Try):  # rejected by the checker; read them anyway
            for body in (getattr(node, "body", []), getattr(node, "orelse", []), getattr(node, "finalbody", [])):
                self.block(body, env, returns)
        # Expr (docstrings, bare calls), Pass, FunctionDef (nested), Assert, ...: contribute nothing.

    def _assign(self, targets: Sequence[ast.expr], value_node: ast.expr, env: dict[str, _Val]) -> None:
        for target in targets:
            if (isinstance(target, ast.Tuple | ast.List) and isinstance(value_node, ast.Tuple | ast.List)
                    and len(target.elts) == len(value_node.elts)):
                for t, v in zip(target.elts, value_node.elts, strict=True):
                    self._bind(t, self.expr(v, env), env)
            else:
                self._bind(target, self.expr(value_node, env), env)

    def _bind(self, target: ast.expr, value: _Val, env: dict[str, _Val]) -> None:
        if isinstance(target, ast.Name):
            env[target.id] = value
        elif isinstance(target, ast.Tuple | ast.List):
            for t in target.elts:  # unpacking a computed value: each part carries all of it
                self._bind(t, value, env)
        elif isinstance(target, ast.Subscript) and isinstance(target.value, ast.Name):
            # `components["x"] = term`: the container now also holds the term.
            base = env.get(target.value.id, _Val())
            merged = _Val(features=base.features + value.features, terms=base.terms + value.as_terms(),
                          kind=base.kind)
            env[target.value.id] = merged

    # ---- expressions -------------------------------------------------------------------------
    def expr(self, node: ast.expr, env: dict[str, _Val]) -> _Val:
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                return _Val()
            return _Val(const=float(node.value))
        if isinstance(node, ast.Name):
            return env.get(node.id, _Val())
        if isinstance(node, ast.BinOp):
            return self._binop(node.op, self.expr(node.left, env), self.expr(node.right, env), node.left,
                               node.right)
        if isinstance(node, ast.UnaryOp):
            operand = self.expr(node.operand, env)
            if isinstance(node.op, ast.USub):
                return _Val(features=operand.features, terms=tuple((-s, h) for s, h in operand.as_terms()),
                            const=None if operand.const is None else -operand.const)
            if isinstance(node.op, ast.Not):
                return _single(operand.features + Counter({"motif:conditional": 1}))
            return operand
        if isinstance(node, ast.Compare | ast.BoolOp):
            parts = [node.left, *node.comparators] if isinstance(node, ast.Compare) else node.values
            return _single(_sum_features(self.expr(p, env) for p in parts) + Counter({"motif:conditional": 1}))
        if isinstance(node, ast.IfExp):
            parts = [self.expr(p, env) for p in (node.test, node.body, node.orelse)]
            return _single(_sum_features(parts) + Counter({"motif:conditional": 1}))
        if isinstance(node, ast.Call):
            return self._call(node, env)
        if isinstance(node, ast.Subscript):
            return self._subscript(node, env)
        if isinstance(node, ast.Attribute):
            base = self.expr(node.value, env)
            return _Val(features=base.features, terms=base.terms)
        if isinstance(node, ast.Tuple | ast.List | ast.Set):
            elts = [self.expr(e, env) for e in node.elts]
            return _Val(features=_sum_features(elts), terms=tuple(t for e in elts for t in e.as_terms()))
        if isinstance(node, ast.Dict):
            values = [self.expr(v, env) for v in node.values]
            return _Val(features=_sum_features(values), terms=tuple(t for v in values for t in v.as_terms()))
        # Anything else (comprehensions, f-strings, ...): whatever its sub-expressions carry.
        children = [self.expr(c, env) for c in ast.iter_child_nodes(node) if isinstance(c, ast.expr)]
        return _single(_sum_features(children))

    def _binop(self, op: ast.operator, left: _Val, right: _Val, left_node: ast.expr, right_node: ast.expr) -> _Val:
        if left.const is not None and right.const is not None:
            return _Val(const=_fold(op, left.const, right.const))
        if isinstance(op, ast.Add | ast.Sub):
            sign = -1 if isinstance(op, ast.Sub) else 1
            if sign < 0 and ((left.features[_ACTION] and right.features[_PREV_ACTION])
                             or (left.features[_PREV_ACTION] and right.features[_ACTION])):
                # action - prev_action: the smoothness signal, not two separate signals.
                features = left.features + right.features
                del features[_ACTION], features[_PREV_ACTION]
                features["signal:smoothness"] += 1
                return _single(features)
            return _Val(features=left.features + right.features,
                        terms=left.as_terms() + tuple((sign * s, h) for s, h in right.as_terms()))
        if isinstance(op, ast.Mult | ast.Div):
            if right.const is not None or (left.const is not None and isinstance(op, ast.Mult)):
                scale, other = (right.const, left) if right.const is not None else (left.const, right)
                flip = -1 if scale is not None and scale < 0 else 1
                return _Val(features=other.features, terms=tuple((flip * s, h) for s, h in other.as_terms()))
            if isinstance(op, ast.Mult) and ast.dump(left_node) == ast.dump(right_node):
                # x * x is x ** 2: one use of x, not two.
                return _single(left.features + Counter({"motif:square": 1}))
            features = left.features + right.features
            if isinstance(op, ast.Mult) and left.has_signal and right.has_signal:
                features["motif:product"] += 1
            sign = math.prod(s for s, _ in left.as_terms()) if len(left.as_terms()) == 1 else 1
            sign *= math.prod(s for s, _ in right.as_terms()) if len(right.as_terms()) == 1 else 1
            return _single(features, sign)
        if isinstance(op, ast.Pow):
            features = left.features + right.features
            if right.const == 2.0:
                features["motif:square"] += 1
            elif right.const == 0.5:
                features["motif:norm"] += 1
            else:
                features["motif:power"] += 1
            return _single(features)
        return _single(left.features + right.features)

    def _call(self, node: ast.Call, env: dict[str, _Val]) -> _Val:
        func = node.func
        # metrics.get("key", default)
        if (isinstance(func, ast.Attribute) and func.attr == "get" and isinstance(func.value, ast.Name)
                and env.get(func.value.id, _Val()).kind == "metrics" and node.args
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            return _single(Counter({f"signal:{canonical_signal(node.args[0].value)}": 1}))
        args = [self.expr(a, env) for a in node.args]
        keywords = {k.arg: self.expr(k.value, env) for k in node.keywords if k.arg is not None}
        if isinstance(func, ast.Name) and func.id in self.functions:
            return self.call_function(self.functions[func.id], args, keywords)
        path = dotted_path(func)
        if path is None or (isinstance(func, ast.Attribute) and path[0] in env and env[path[0]].features):
            # A method of a computed value (x.sum(), components.values()): the value is the first argument.
            name = func.attr if isinstance(func, ast.Attribute) else ""
            args = [self.expr(func.value, env) if isinstance(func, ast.Attribute) else self.expr(func, env), *args]
        else:
            name = path[-1]
        everything = [*args, *keywords.values()]
        if name in _LINEAR_CALLS:
            return _Val(features=_sum_features(everything), terms=tuple(t for a in everything for t in a.as_terms()))
        features = _sum_features(everything)
        motif = _CALL_MOTIFS.get(name)
        if motif is not None:
            features[f"motif:{motif}"] += 1
        if motif == "clip" and _is_backward(name, args):
            features["motif:backward"] += 1
        return _single(features)

    def _subscript(self, node: ast.Subscript, env: dict[str, _Val]) -> _Val:
        base = self.expr(node.value, env)
        index = node.slice
        if base.kind == "metrics":
            if isinstance(index, ast.Constant) and isinstance(index.value, str):
                return _single(Counter({f"signal:{canonical_signal(index.value)}": 1}))
            return _single(Counter({"signal:metrics": 1}))
        if base.kind == "obs":
            return _single(Counter(self._obs_signals(index, env)))
        return _single(base.features + self.expr(index, env).features)

    def _obs_signals(self, index: ast.expr, env: dict[str, _Val]) -> dict[str, int]:
        """Signals of obs[i] / obs[a:b], from the task's observation layout when it is known."""
        if self.obs_fields is None:
            return {"signal:observation": 1}
        if isinstance(index, ast.Slice):
            lo = self.expr(index.lower, env).const if index.lower is not None else 0.0
            hi = self.expr(index.upper, env).const if index.upper is not None else float(self.obs_fields[-1][1])
            if lo is None or hi is None or index.step is not None:
                return {"signal:observation": 1}
            wanted = range(int(lo), int(hi))
        else:
            i = self.expr(index, env).const
            if i is None:
                return {"signal:observation": 1}
            wanted = range(int(i), int(i) + 1)
        out: dict[str, int] = {}
        for start, stop, name in self.obs_fields:
            for j in wanted:
                if start <= j < stop:
                    component = j - start if stop - start > 1 else None
                    out[f"signal:{canonical_signal(name, component)}"] = 1
        return out or {"signal:observation": 1}


def _is_backward(name: str, args: Sequence[_Val]) -> bool:
    """max(-forward, 0) / relu(-forward) / min(forward, 0): a penalty on backward motion only."""
    clamps_at_zero = any(a.const == 0.0 for a in args)
    for arg in args:
        if arg.features["signal:forward"] and arg.const is None:
            negated = all(sign < 0 for sign, _ in arg.as_terms())
            if name in ("minimum", "min"):
                if clamps_at_zero and not negated:
                    return True
            elif negated and (clamps_at_zero or name == "relu"):
                return True
    return False


def _fold(op: ast.operator, a: float, b: float) -> float | None:
    try:
        if isinstance(op, ast.Add):
            return a + b
        if isinstance(op, ast.Sub):
            return a - b
        if isinstance(op, ast.Mult):
            return a * b
        if isinstance(op, ast.Div):
            return a / b
        if isinstance(op, ast.Pow):
            value = a**b
            return float(value) if isinstance(value, int | float) else None
    except (ZeroDivisionError, OverflowError):
        return None
    return None


def _obs_layout(task: str) -> list[tuple[int, int, str]]:
    from shared.tasks import get_task  # imported on demand: the task registry pulls in JAX

    return [(f.start, f.stop, f.name) for f in get_task(task).obs_fields]


def feature_vector(source: str, task: str | None = None, entry: str = ENTRY_POINT) -> dict[str, float]:
    """Term-frequency features of a reward program: `signal:<canonical signal>` and `motif:<motif>` counts.

    The program is read through its entry function (`compute_reward`, or the only top-level function):
    arguments by position (obs, action, prev_action, dt, metrics), helpers and variables inlined.
    With `task`, `obs[i]` reads map through the task's observation layout; without, they count as
    `signal:observation`. Raises ValueError for source that does not parse (naming the line) or that
    has no entry function.
    """
    try:
        tree = parse_source(source, filename="<reward>")
    except SyntaxError as exc:
        raise ValueError(f"reward source does not parse: line {exc.lineno}: {exc.msg}") from None
    assert isinstance(tree, ast.Module)
    functions = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    fdef = next((f for f in functions if f.name == entry), functions[0] if len(functions) == 1 else None)
    if fdef is None:
        names = [f.name for f in functions]
        raise ValueError(f"reward source has no top-level function {entry!r} (functions: {names}); "
                         f"a reward program defines {entry}(obs, action, prev_action, dt, metrics)")
    evaluator = _Evaluator(tree, _obs_layout(task) if task is not None else None)
    specials = [
        _Val(features=Counter({"signal:observation": 1}), kind="obs"),
        _single(Counter({_ACTION: 1})),
        _single(Counter({_PREV_ACTION: 1})),
        _Val(),  # dt: a constant of the task, no signal
        _Val(kind="metrics"),
    ]
    reward = evaluator.call_function(fdef, specials, {})
    features = Counter(reward.features)
    # A current action never differenced with the previous one is effort; a lone previous action, smoothness.
    features["signal:control_cost"] += features.pop(_ACTION, 0)
    features["signal:smoothness"] += features.pop(_PREV_ACTION, 0)
    terms = reward.as_terms()
    features["motif:penalty"] += sum(1 for sign, has_signal in terms if sign < 0 and has_signal)
    features["motif:bonus"] += sum(1 for sign, has_signal in terms if sign > 0 and has_signal)
    return {k: float(v) for k, v in sorted(features.items()) if v > 0}


def cosine(a: Mapping[str, float], b: Mapping[str, float]) -> float:
    """Cosine similarity of two sparse vectors; 0.0 when either is empty (all zero): no structure, no match."""
    dot = sum(float(v) * float(b[k]) for k, v in a.items() if k in b)
    na = math.sqrt(sum(float(v) ** 2 for v in a.values()))
    nb = math.sqrt(sum(float(v) ** 2 for v in b.values()))
    if na == 0.0 or nb == 0.0:
        return 0.0
    return dot / (na * nb)


def similarity_matrix(groups: Mapping[str, Sequence[str]], task: str | None = None
                      ) -> tuple[list[str], np.ndarray]:
    """Mean pairwise cosine between labelled groups of reward sources (e.g. method → programs of one task).

    Off the diagonal: the mean over every (program of A, program of B) pair. On the diagonal: the mean
    over distinct pairs within the group, 1.0 for a group of one program. Returns (labels, matrix).
    """
    labels = list(groups)
    for label in labels:
        if not groups[label]:
            raise ValueError(f"group {label!r} has no reward programs; every group needs at least one")
    cache: dict[str, dict[str, float]] = {}

    def features(source: str) -> dict[str, float]:
        if source not in cache:
            cache[source] = feature_vector(source, task=task)
        return cache[source]

    vectors = {label: [features(s) for s in groups[label]] for label in labels}
    n = len(labels)
    matrix = np.zeros((n, n))
    for i, a in enumerate(labels):
        for j in range(i, n):
            b = labels[j]
            if i == j:
                pairs = list(combinations(vectors[a], 2))
                matrix[i, i] = 1.0 if not pairs else float(np.mean([cosine(x, y) for x, y in pairs]))
            else:
                value = float(np.mean([cosine(x, y) for x in vectors[a] for y in vectors[b]]))
                matrix[i, j] = matrix[j, i] = value
    return labels, matrix


def mean_over_tasks(matrices: Mapping[str, tuple[Sequence[str], np.ndarray]] | Sequence[tuple[Sequence[str],
                                                                                                np.ndarray]]
                    ) -> tuple[list[str], np.ndarray]:
    """Average per-task similarity matrices cell by cell (the paper: per environment, then averaged).

    Labels are the union in first-seen order; a cell is the mean over the tasks that have both labels
    (NaN when none has).
    """
    items = list(matrices.values()) if isinstance(matrices, Mapping) else list(matrices)
    if not items:
        raise ValueError("mean_over_tasks needs at least one (labels, matrix) pair")
    labels: list[str] = []
    for task_labels, matrix in items:
        m = np.asarray(matrix, dtype=float)
        if m.shape != (len(task_labels), len(task_labels)):
            raise ValueError(f"a matrix of shape {m.shape} does not match its {len(task_labels)} labels")
        labels.extend(label for label in task_labels if label not in labels)
    index = {label: i for i, label in enumerate(labels)}
    total = np.zeros((len(labels), len(labels)))
    count = np.zeros((len(labels), len(labels)))
    for task_labels, matrix in items:
        m = np.asarray(matrix, dtype=float)
        idx = [index[label] for label in task_labels]
        total[np.ix_(idx, idx)] += m
        count[np.ix_(idx, idx)] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return labels, mean
