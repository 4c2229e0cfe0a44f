"""usv_marl.compilation: the flat layout of a step's state and the traced step (``Traced``)."""

from typing import NamedTuple

import pytest
import torch

from usv_marl.compilation import Layout, Traced


class Inner(NamedTuple):
    a: torch.Tensor
    b: object


class Outer(NamedTuple):
    inner: Inner
    c: torch.Tensor
    d: tuple


def _tree():
    return (
        Outer(Inner(torch.ones(2), None), torch.zeros(3, dtype=torch.long), (torch.eye(2),)),
        True,
    )


def test_a_layout_flattens_to_the_tensors_and_back():
    tree = _tree()
    lay = Layout(tree)
    flat = lay.flatten(tree)
    assert lay.n == 3 and all(isinstance(x, torch.Tensor) for x in flat)
    assert flat[0] is tree[0].inner.a and flat[2] is tree[0].d[0]
    back = lay.unflatten([x + 1 for x in flat])
    assert type(back[0]) is Outer and type(back[0].inner) is Inner
    assert back[0].inner.b is None and back[1] is True and isinstance(back[0].d, tuple)
    torch.testing.assert_close(back[0].c, torch.ones(3, dtype=torch.long))
    # what a layout depends on: nesting, constants, shapes and dtypes
    other = (tree[0]._replace(c=torch.zeros(4, dtype=torch.long)), True)
    assert Layout(other).signature != lay.signature
    assert Layout((tree[0], False)).signature != lay.signature


def _step(s: Outer, flag: bool):
    x = s.inner.a * 2 + s.d[0].sum()
    return Outer(Inner(x, None), s.c + 1, (s.d[0].T,)), (x.sum() if flag else x.mean())


def test_a_traced_function_gives_the_eager_results():
    """Over several calls, with a transposed (non-contiguous) input, after a relayout to new
    shapes (traced again), and for each value of a constant argument (its own graph)."""
    f = Traced(_step, "test.compile")
    s = _tree()[0]
    for flag in (True, False, True):
        for _ in range(3):
            got, want = f(s, flag), _step(s, flag)
            for x, y in zip(Layout(want).flatten(want), Layout(got).flatten(got), strict=True):
                torch.testing.assert_close(x, y)
            s = got[0]
        f.relayout()
    assert f.traces == 2 and not f.fell_back
    t = s._replace(d=(torch.arange(6.0).reshape(3, 2).T[:, :2],))  # strides (1, 2)
    torch.testing.assert_close(f(t, True)[1], _step(t, True)[1])
    assert f.traces == 2
    f.relayout()
    big = s._replace(inner=Inner(torch.ones(5), None))
    torch.testing.assert_close(f(big, True)[1], _step(big, True)[1])
    assert f.traces == 3


def test_a_shape_change_without_relayout_is_an_error_not_a_result():
    f = Traced(_step, "test.compile")
    s = _tree()[0]
    f(s, True)
    with pytest.raises(AssertionError):
        f(s._replace(inner=Inner(torch.ones(5), None)), True)
