"""Expression parser (precedence, parentheses, errors) and Kleene three-valued logic."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fdir.expressions import And, ExpressionError, Name, Not, Or, Truth, evaluate, names, parse, render

T, F, U = Truth.TRUE, Truth.FALSE, Truth.UNKNOWN


def test_precedence_not_then_and_then_or():
    assert parse("a or b and c") == Or((Name("a"), And((Name("b"), Name("c")))))
    assert parse("not a and b") == And((Not(Name("a")), Name("b")))
    assert parse("a and b or c and d") == Or((And((Name("a"), Name("b"))), And((Name("c"), Name("d")))))
    assert parse("not not a") == Not(Not(Name("a")))


def test_parentheses_override_precedence():
    assert parse("(a or b) and c") == And((Or((Name("a"), Name("b"))), Name("c")))
    assert parse("not (a or b)") == Not(Or((Name("a"), Name("b"))))
    assert parse("  ((a))  ") == Name("a")


def test_chains_are_flat_and_names_collected():
    expr = parse("a and b and c or d")
    assert expr == Or((And((Name("a"), Name("b"), Name("c"))), Name("d")))
    assert names(expr) == {"a", "b", "c", "d"}


@pytest.mark.parametrize(("text", "fragment"), [
    ("", "empty expression"),
    ("   ", "empty expression"),
    ("a and", "ends early"),
    ("(a or b", "missing ')'"),
    ("a)", "unexpected ')'"),
    ("a b", "unexpected 'b'"),
    ("and a", "unexpected 'and'"),
    ("a & b", "unexpected character '&'"),
    ("not", "ends early"),
    ("a or ()", "unexpected ')'"),
    ("tilt.high", "unexpected character '.'"),
])
def test_syntax_errors_say_what_and_where(text, fragment):
    with pytest.raises(ExpressionError) as info:
        parse(text)
    assert fragment in str(info.value)
    assert "column" in str(info.value) and repr(text) in str(info.value)


def test_error_column_points_at_the_problem():
    with pytest.raises(ExpressionError) as info:
        parse("a and b c")
    assert info.value.column == 8


def test_kleene_truth_tables():
    lookup = {"t": T, "f": F, "u": U}
    cases = {
        "t and u": U, "f and u": F, "u and u": U, "t and t": T,
        "t or u": T, "f or u": U, "u or u": U, "f or f": F,
        "not u": U, "not t": F, "not f": T,
    }
    for text, expected in cases.items():
        assert evaluate(parse(text), lookup.__getitem__) is expected, text


def _expr(depth: int) -> st.SearchStrategy:
    leaf = st.sampled_from(["a", "b", "c", "d"]).map(Name)
    return st.recursive(leaf, lambda inner: st.one_of(
        inner.map(Not),
        st.lists(inner, min_size=2, max_size=3).map(lambda xs: And(tuple(xs))),
        st.lists(inner, min_size=2, max_size=3).map(lambda xs: Or(tuple(xs))),
    ), max_leaves=depth)


def _reference(expr, values: dict[str, bool]) -> bool:
    """Two-valued oracle written with Python's own operators."""
    if isinstance(expr, Name):
        return values[expr.name]
    if isinstance(expr, Not):
        return not _reference(expr.operand, values)
    results = [_reference(o, values) for o in expr.operands]
    return all(results) if isinstance(expr, And) else any(results)


@given(_expr(12))
def test_render_then_parse_keeps_meaning_over_all_assignments(expr):
    reparsed = parse(render(expr))
    for combo in itertools.product([T, F, U], repeat=4):
        env = dict(zip("abcd", combo, strict=True))
        assert evaluate(reparsed, env.__getitem__) is evaluate(expr, env.__getitem__)


@given(_expr(12))
def test_two_valued_inputs_give_classical_logic(expr):
    for combo in itertools.product([True, False], repeat=4):
        env = dict(zip("abcd", combo, strict=True))
        truth = evaluate(expr, lambda n, env=env: T if env[n] else F)
        assert truth is (T if _reference(expr, env) else F)


@given(_expr(8), _expr(8))
def test_de_morgan_holds_in_three_valued_logic(x, y):
    for combo in itertools.product([T, F, U], repeat=4):
        env = dict(zip("abcd", combo, strict=True))
        left = evaluate(Not(And((x, y))), env.__getitem__)
        right = evaluate(Or((Not(x), Not(y))), env.__getitem__)
        assert left is right


@given(_expr(12))
def test_unknown_never_becomes_true_by_negation_alone(expr):
    """Replacing TRUE/FALSE inputs by UNKNOWN can only move the result towards UNKNOWN (monotonicity)."""
    for combo in itertools.product([T, F], repeat=4):
        env = dict(zip("abcd", combo, strict=True))
        known = evaluate(expr, env.__getitem__)
        fuzzy = dict(env, a=U)
        result = evaluate(expr, fuzzy.__getitem__)
        assert result is known or result is U
