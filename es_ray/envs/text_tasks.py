"""Text tasks for a language model (`llm.task`): each makes problems from a random generator
and scores a completion. A plug-in kind like the others (es_ray.registry.TASKS): a class
built as `Task(**llm.task_kwargs)` with

    problem(rng: np.random.Generator) -> Problem     # a prompt, and what the reward needs
    reward(problem: Problem, completion: str) -> float

An episode of a candidate is `llm.problems` problems drawn from its episode seed, each
completed greedily (es_ray.play.language); its return is their mean reward. No torch here.

Countdown (as Qiu et al. 2025 fine-tune on, after TinyZero): given numbers and a target, write
an arithmetic expression that uses each number once and equals the target. Problems are
made here, never downloaded: the numbers are drawn, then combined by a random expression, so
that every target can be reached.
"""

from __future__ import annotations

import ast
import math
import operator
import re
from collections import Counter
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Problem:
    prompt: str
    numbers: tuple[int, ...]
    target: int


def check_task(obj) -> None:
    """What a task plug-in must be (es_ray.registry's validator): a class with `problem` and
    `reward`."""
    methods = ("problem", "reward")
    if not isinstance(obj, type) or not all(hasattr(obj, m) and callable(getattr(obj, m)) for m in methods):
        raise TypeError(f"{obj!r} is not a class with problem(rng) and reward(problem, completion) methods")


def reward_number(value) -> float | None:
    """A reward as a float, or None when it is not a finite real number (True and False count
    as 1 and 0, as numpy's do)."""
    if isinstance(value, (bool, np.bool_)):
        return float(value)
    if not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(float(value)):
        return None
    return float(value)


def check_reward(task, rng: np.random.Generator) -> None:
    """Before a run: `task`'s reward on a problem it makes, for an empty completion and for one
    that is the problem's first number, is a finite number; ValueError saying what it did."""
    problem = task.problem(rng)
    numbers = getattr(problem, "numbers", ()) or ("1",)
    for completion in ("", str(numbers[0])):
        try:
            value = task.reward(problem, completion)
        except Exception as exc:  # noqa: BLE001  (a plug-in's reward: whatever it raises is named)
            raise ValueError(f"reward raised {type(exc).__name__}: {exc} on the completion {completion!r}") from None
        if reward_number(value) is None:
            raise ValueError(f"reward returned {value!r} ({type(value).__name__}) on the completion {completion!r}")


class SafeReward:
    """A task's reward during a run: a completion whose reward raises, or is not a finite
    number, scores 0, and the first such completion of this process is warned about, with its
    problem (`warn`: one line), so that one bad completion does not stop a run of hours."""

    def __init__(self, task, warn):
        self.task, self.warn, self.warned = task, warn, False

    def __call__(self, problem, completion: str) -> float:
        try:
            value = reward_number(self.task.reward(problem, completion))
            why = None if value is not None else "did not return a finite number"
        except Exception as exc:  # noqa: BLE001  (a plug-in's reward: whatever it raises scores 0)
            value, why = None, f"raised {type(exc).__name__}: {exc}"
        if value is not None:
            return value
        if not self.warned:
            self.warned = True
            prompt = getattr(problem, "prompt", problem)
            self.warn(
                f"reward of {type(self.task).__name__} {why} on the completion {completion!r} of the problem "
                f"{prompt!r}: that completion scores 0 (said once per worker)"
            )
        return 0.0


TEMPLATE = (
    "Using the numbers {numbers}, create an equation that equals {target}. You can use basic arithmetic "
    "operations (+, -, *, /) and each number can only be used once. Answer: "
)
_OPERATORS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}
_EXPRESSION = re.compile(r"[0-9+\-*/() ]*")


class Countdown:
    """`count` numbers in [low, high] and a target in [1, max_target] that some expression of
    them all reaches; the prompt is `template` with {numbers} and {target} filled in. Reward
    (TinyZero's): 1 for an expression that uses exactly the given numbers, each once, and
    equals the target; `format_score` for a well-formed expression of some of the numbers,
    each at most once; 0 otherwise. The expression is the completion's first line up to the
    first character that cannot be part of one (an "=" and what follows it are dropped)."""

    def __init__(
        self,
        count: int = 3,
        low: int = 1,
        high: int = 20,
        max_target: int = 100,
        template: str = TEMPLATE,
        format_score: float = 0.1,
    ):
        if count < 1 or low < 1 or high < low or max_target < 1:
            raise ValueError(f"Countdown needs count >= 1 and 1 <= low <= high, got {count}, {low}, {high}")
        self.count, self.low, self.high, self.max_target = count, low, high, max_target
        self.template, self.format_score = template, format_score

    def problem(self, rng: np.random.Generator) -> Problem:
        while True:  # a target in range comes within a few tries
            numbers = [int(n) for n in rng.integers(self.low, self.high + 1, size=self.count)]
            value = self._combine(numbers, rng)
            if value is not None and value == int(value) and 1 <= value <= self.max_target:
                target = int(value)
                shown = "[" + ", ".join(map(str, numbers)) + "]"
                return Problem(self.template.format(numbers=shown, target=target), tuple(numbers), target)

    @staticmethod
    def _combine(numbers: list[int], rng: np.random.Generator) -> float | None:
        """A random expression of all `numbers` (in a random order, a random operator at each
        join, division only where exact); its value."""
        values = [float(numbers[k]) for k in rng.permutation(len(numbers))]
        while len(values) > 1:
            i = int(rng.integers(len(values) - 1))
            a, b = values[i], values[i + 1]
            op = int(rng.integers(4))
            if op == 3 and (b == 0 or a % b):
                op = 0
            values[i : i + 2] = [(a + b, a - b, a * b, a / b if op == 3 else 0.0)[op]]
        return values[0]

    def reward(self, problem: Problem, completion: str) -> float:
        text = completion.split("\n", 1)[0].split("=", 1)[0]
        expression = _EXPRESSION.match(text).group().strip()
        if not expression:
            return 0.0
        parsed = _evaluate(expression)
        if parsed is None:
            return 0.0
        value, used = parsed
        given = Counter(problem.numbers)
        if any(used[n] > given[n] for n in used):
            return 0.0
        if used == given and math.isclose(value, problem.target, rel_tol=0, abs_tol=1e-6):
            return 1.0
        return self.format_score


def _evaluate(expression: str) -> tuple[float, Counter] | None:
    """The value of an arithmetic expression of integers, + - * / and parentheses, and the
    integers it uses; None if it is anything else (or divides by zero)."""
    try:
        tree = ast.parse(expression, mode="eval").body
    except SyntaxError:
        return None
    used: Counter = Counter()

    def value(node) -> float:
        if isinstance(node, ast.Constant) and type(node.value) is int:
            used[node.value] += 1
            return float(node.value)
        if isinstance(node, ast.BinOp) and type(node.op) in _OPERATORS:
            return _OPERATORS[type(node.op)](value(node.left), value(node.right))
        raise ValueError(ast.dump(node))

    try:
        return value(tree), used
    except (ValueError, ZeroDivisionError):
        return None
