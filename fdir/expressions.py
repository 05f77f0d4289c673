"""Boolean expressions over watchpoint names, with Kleene three-valued logic.

Grammar (a tiny recursive-descent parser; nothing is ever handed to `eval`):

    expr     := and_expr ("or" and_expr)*
    and_expr := not_expr ("and" not_expr)*
    not_expr := "not" not_expr | atom
    atom     := NAME | "(" expr ")"

so `not` binds tightest, then `and`, then `or`, as in Python. NAME is an identifier
(`[A-Za-z_][A-Za-z0-9_]*`) other than the three keywords.

Values are three-valued (`Truth`): TRUE, FALSE and UNKNOWN (a watchpoint that is STALE or in ERROR,
unless its actionpoint maps those to TRUE or FALSE). Kleene's strong logic is used: `a and b` is FALSE
as soon as one side is FALSE, `a or b` is TRUE as soon as one side is TRUE, `not UNKNOWN` is UNKNOWN.
Mapping UNKNOWN to FALSE before combining would be wrong: `not stale_thing` would then come out TRUE.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Callable
from dataclasses import dataclass

KEYWORDS = frozenset({"and", "or", "not"})


class Truth(enum.Enum):
    """A three-valued truth value."""

    FALSE = 0
    UNKNOWN = 1
    TRUE = 2

    def __invert__(self) -> Truth:
        return _NOT[self]


_NOT = {Truth.TRUE: Truth.FALSE, Truth.FALSE: Truth.TRUE, Truth.UNKNOWN: Truth.UNKNOWN}


class ExpressionError(ValueError):
    """An expression that does not parse, with the column where it went wrong."""

    def __init__(self, text: str, column: int, reason: str) -> None:
        super().__init__(f"{reason} at column {column + 1} in {text!r}")
        self.text = text
        self.column = column
        self.reason = reason


@dataclass(frozen=True)
class Name:
    name: str


@dataclass(frozen=True)
class Not:
    operand: Expr


@dataclass(frozen=True)
class And:
    operands: tuple[Expr, ...]


@dataclass(frozen=True)
class Or:
    operands: tuple[Expr, ...]


Expr = Name | Not | And | Or

_TOKEN = re.compile(r"\s*(?:(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<paren>[()]))")


def _tokenise(text: str) -> list[tuple[str, int]]:
    """(token, column) pairs; anything that is neither a name nor a parenthesis is an error."""
    tokens: list[tuple[str, int]] = []
    pos = 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _TOKEN.match(text, pos)
        if m is None:
            column = pos + len(text[pos:]) - len(text[pos:].lstrip())
            raise ExpressionError(text, column, f"unexpected character {text[column]!r}")
        token = m.group("name") or m.group("paren")
        tokens.append((token, m.start("name") if m.group("name") else m.start("paren")))
        pos = m.end()
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokenise(text)
        self.index = 0

    def peek(self) -> str | None:
        return self.tokens[self.index][0] if self.index < len(self.tokens) else None

    def column(self) -> int:
        return self.tokens[self.index][1] if self.index < len(self.tokens) else len(self.text)

    def take(self) -> str:
        token = self.tokens[self.index][0]
        self.index += 1
        return token

    def parse(self) -> Expr:
        if not self.tokens:
            raise ExpressionError(self.text, 0, "empty expression")
        expr = self.or_expr()
        if self.peek() is not None:
            raise ExpressionError(self.text, self.column(), f"unexpected {self.peek()!r} (expected 'and', "
                                  "'or' or the end)")
        return expr

    def or_expr(self) -> Expr:
        operands = [self.and_expr()]
        while self.peek() == "or":
            self.take()
            operands.append(self.and_expr())
        return operands[0] if len(operands) == 1 else Or(tuple(operands))

    def and_expr(self) -> Expr:
        operands = [self.not_expr()]
        while self.peek() == "and":
            self.take()
            operands.append(self.not_expr())
        return operands[0] if len(operands) == 1 else And(tuple(operands))

    def not_expr(self) -> Expr:
        if self.peek() == "not":
            self.take()
            return Not(self.not_expr())
        return self.atom()

    def atom(self) -> Expr:
        token = self.peek()
        column = self.column()
        if token is None:
            raise ExpressionError(self.text, column,
                                  "expression ends early (expected a watchpoint name or '(')")
        if token == "(":
            self.take()
            inner = self.or_expr()
            if self.peek() != ")":
                raise ExpressionError(self.text, self.column(), "missing ')'")
            self.take()
            return inner
        if token == ")" or token in KEYWORDS:
            raise ExpressionError(self.text, column,
                                  f"unexpected {token!r} (expected a watchpoint name or '(')")
        self.take()
        return Name(token)


def parse(text: str) -> Expr:
    """Parse an expression; raises ExpressionError naming the column of the first problem."""
    return _Parser(text).parse()


def names(expr: Expr) -> frozenset[str]:
    """Every name the expression refers to."""
    if isinstance(expr, Name):
        return frozenset({expr.name})
    if isinstance(expr, Not):
        return names(expr.operand)
    found: frozenset[str] = frozenset()
    for operand in expr.operands:
        found |= names(operand)
    return found


def evaluate(expr: Expr, lookup: Callable[[str], Truth]) -> Truth:
    """Kleene three-valued evaluation; `lookup` gives each name's value."""
    if isinstance(expr, Name):
        return lookup(expr.name)
    if isinstance(expr, Not):
        return ~evaluate(expr.operand, lookup)
    values = [evaluate(operand, lookup) for operand in expr.operands]
    if isinstance(expr, And):
        return min(values, key=lambda v: v.value)
    return max(values, key=lambda v: v.value)


def render(expr: Expr) -> str:
    """Canonical text of an expression (parenthesised only where precedence needs it)."""
    if isinstance(expr, Name):
        return expr.name
    if isinstance(expr, Not):
        inner = render(expr.operand)
        return f"not {inner}" if isinstance(expr.operand, Name | Not) else f"not ({inner})"
    if isinstance(expr, And):
        return " and ".join(f"({render(o)})" if isinstance(o, Or) else render(o) for o in expr.operands)
    return " or ".join(render(o) for o in expr.operands)
