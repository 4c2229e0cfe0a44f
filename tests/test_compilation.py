"""usv_marl.compilation: the flat layout of a step's state and the traced step (``Traced``), in
the process and as an ahead-of-time package."""

import logging
import shutil
from typing import NamedTuple

import pytest
import torch

from usv_marl.compilation import Layout, Traced, packages_dir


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


def _agrees(f, fn, s, flag=True):
    """f(s, flag) is fn(s, flag), leaf by leaf; returns it."""
    got, want = f(s, flag), fn(s, flag)
    for x, y in zip(Layout(want).flatten(want), Layout(got).flatten(got), strict=True):
        torch.testing.assert_close(x, y)
    return got


def test_a_traced_function_gives_the_eager_results():
    """Over several calls, with a transposed (non-contiguous) input, after a relayout to new
    shapes (traced again), and for each value of a constant argument (its own graph)."""
    f = Traced(_step, "test.compile")
    s = _tree()[0]
    for flag in (True, False, True):
        for _ in range(3):
            s = _agrees(f, _step, s, flag)[0]
        f.relayout()
    assert f.traces == 2 and not f.fell_back
    t = s._replace(d=(torch.arange(6.0).reshape(3, 2).T[:, :2],))  # strides (1, 2)
    torch.testing.assert_close(f(t, True)[1], _step(t, True)[1])
    assert f.traces == 2
    f.relayout()
    big = s._replace(inner=Inner(torch.ones(5), None))
    torch.testing.assert_close(f(big, True)[1], _step(big, True)[1])
    assert f.traces == 3


def test_a_traced_function_returns_its_outputs_dense_as_built():
    """A graph returns an output that is a permutation of contiguous (columns stacked as
    planes, then moved last) as it was built, and copies only an output that is not dense."""

    def planes(x):
        cols = torch.stack((x, 2.0 * x, x + 1.0), dim=0).permute(1, 2, 0)  # (E, A, 3) of planes
        return cols, cols[:, :1, :]  # the second is not dense

    f = Traced(planes, "test.compile")
    x = torch.rand(8, 3)
    cols, sliced = f(x)
    torch.testing.assert_close(cols, planes(x)[0])
    torch.testing.assert_close(sliced, planes(x)[1])
    assert not cols.is_contiguous() and cols.permute(2, 0, 1).is_contiguous()
    assert sliced.is_contiguous()


def test_a_shape_change_without_relayout_is_an_error_not_a_result():
    f = Traced(_step, "test.compile")
    s = _tree()[0]
    f(s, True)
    with pytest.raises(AssertionError):
        f(s._replace(inner=Inner(torch.ones(5), None)), True)


# ------------------------------------------------------------- ahead-of-time packages


def _other_step(s: Outer, flag: bool):
    """_step's layout with other values: what a stale package would be for it."""
    x = s.inner.a * 3 + s.d[0].sum()
    return Outer(Inner(x, None), s.c + 2, (s.d[0].T,)), (x.sum() if flag else x.mean())


@pytest.fixture
def package_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    return packages_dir()


@pytest.fixture(scope="module")
def built_package(tmp_path_factory):
    """An Inductor cache folder in which the first ``Traced`` of ``_step`` under key "k" built
    its package (one build for the module's tests); returns (folder, that Traced)."""
    cache = tmp_path_factory.mktemp("inductor")
    with pytest.MonkeyPatch.context() as m:
        m.setenv("TORCHINDUCTOR_CACHE_DIR", str(cache))
        first = Traced(_step, "test.compile", key="k")
        _agrees(first, _step, _tree()[0])
    return cache, first


@pytest.fixture
def cache_with_package(built_package, tmp_path, monkeypatch):
    """A copy of ``built_package``'s folder as this test's Inductor cache; returns its packages'
    folder."""
    cache = tmp_path / "inductor"
    shutil.copytree(built_package[0], cache)
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(cache))
    return packages_dir()


@pytest.mark.slow
def test_a_keyed_step_is_built_once_and_loaded_by_the_next_without_the_compiler(
    built_package, cache_with_package, monkeypatch
):
    """The first Traced of a key builds its package; a second with the same key loads it
    (with the compiler gone: no trace, no compile) and gives the eager results, also for a
    transposed input; another key is another package."""
    s, first = _tree()[0], built_package[1]
    assert (first.traces, first.loads) == (1, 0) and not first.fell_back
    assert len(list(cache_with_package.glob("*.pt2"))) == 1

    def gone(*args, **kwargs):
        raise AssertionError("compiled although the package was in the cache")

    with monkeypatch.context() as m:
        m.setattr(torch._inductor, "aoti_compile_and_package", gone)
        m.setattr(torch._inductor, "standalone_compile", gone)
        m.setattr(torch.export, "export", gone)
        second = Traced(_step, "test.compile", key="k")
        for _ in range(3):
            _agrees(second, _step, s)
        t = s._replace(d=(torch.arange(6.0).reshape(3, 2).T[:, :2],))  # strides (1, 2)
        _agrees(second, _step, t)
    assert (second.traces, second.loads) == (0, 1) and not second.fell_back
    _agrees(Traced(_step, "test.compile", key="other"), _step, s)
    assert len(list(cache_with_package.glob("*.pt2"))) == 2


@pytest.mark.slow
def test_a_package_that_is_not_the_step_is_built_again_never_used(cache_with_package, caplog):
    """A key that does not name what the function closes over (here: another function under
    the same key as ``_step``'s package) or a damaged file: the first call's check against the
    eager step finds it, warns in one line and builds the package again; the results are the
    function's own."""
    s = _tree()[0]
    with caplog.at_level(logging.WARNING, logger="usv_marl"):
        stale = Traced(_other_step, "test.compile", key="k")
        _agrees(stale, _other_step, s)
    (rec,) = [r for r in caplog.records if r.name == "usv_marl"]
    assert "did not give the eager step's results" in rec.getMessage()
    assert "\n" not in rec.getMessage() and (stale.traces, stale.loads) == (1, 0)
    (path,) = cache_with_package.glob("*.pt2")
    path.write_bytes(b"not a package")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="usv_marl"):
        damaged = Traced(_other_step, "test.compile", key="k")
        _agrees(damaged, _other_step, s)
    (rec,) = [r for r in caplog.records if r.name == "usv_marl"]
    assert "could not be loaded" in rec.getMessage() and damaged.traces == 1


@pytest.mark.slow
def test_a_shape_change_without_relayout_is_an_error_for_a_package(cache_with_package):
    f = Traced(_step, "test.compile", key="k")  # loads the package
    s = _tree()[0]
    f(s, True)
    assert f.loads == 1
    with pytest.raises(RuntimeError, match="unmatched"):
        f(s._replace(inner=Inner(torch.ones(5), None)), True)


def test_a_package_that_cannot_be_built_falls_back_to_the_in_process_compile(
    package_cache, monkeypatch, caplog
):
    """A package that cannot be built (here: as with a cache folder it cannot write): one
    warning line, then the step compiled in the process, with the eager results."""

    def unwritable(*args, **kwargs):
        raise PermissionError("[Errno 13] Permission denied: '/read-only/cache'\n(traceback)")

    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", unwritable)
    f = Traced(_step, "test.compile", key="k")
    with caplog.at_level(logging.WARNING, logger="usv_marl"):
        _agrees(f, _step, _tree()[0])
    (rec,) = [r for r in caplog.records if r.name == "usv_marl"]
    msg = rec.getMessage()
    assert "could not build the step's package (PermissionError" in msg and "\n" not in msg
    assert f.traces == 1 and not f.fell_back and not list(package_cache.glob("*.pt2"))


# ------------------------------------------------------------- code generation settings


@pytest.mark.parametrize(
    "isa, vendor, want",
    [
        ("avx2", "AuthenticAMD", {"cpp.enable_loop_tail_vec": False}),
        ("avx512", "AuthenticAMD", {}),
        ("avx2", "GenuineIntel", {}),
        ("avx512", "GenuineIntel", {}),
    ],
)
def test_masked_tail_loops_are_turned_off_only_for_avx2_on_amd(isa, vendor, want, monkeypatch):
    import torch._inductor.cpu_vec_isa as vec_isa

    from usv_marl import compilation

    monkeypatch.setattr(vec_isa, "pick_vec_isa", lambda: isa)
    monkeypatch.setattr(compilation, "_cpu_vendor", lambda: vendor)
    compilation._codegen_options.cache_clear()
    try:
        assert compilation.codegen_options() == want
        compilation.codegen_options()["cpp.enable_loop_tail_vec"] = True  # a caller's own copy
        assert compilation.codegen_options() == want
    finally:
        compilation._codegen_options.cache_clear()


def _leader_broadcast(x):
    """The envs' pattern: agent 0's value broadcast to the others, A = 3 innermost."""
    return torch.atan2(x - x[:, :1], x + 1.0), (x * x[:, :1]).sum(dim=1)


def test_a_traced_graph_is_built_with_the_codegen_options(package_cache, monkeypatch):
    """Both builds (in the process, and the package) compile under codegen_options(), and
    the graph built without masked tail loops gives the eager results."""
    from torch._inductor import config

    from usv_marl import compilation

    opts = {"cpp.enable_loop_tail_vec": False}
    monkeypatch.setattr(compilation, "codegen_options", lambda: dict(opts))
    seen = []
    standalone = torch._inductor.standalone_compile

    def spy_standalone(*args, **kwargs):
        seen.append(("in process", config.cpp.enable_loop_tail_vec))
        return standalone(*args, **kwargs)

    package = torch._inductor.aoti_compile_and_package

    def spy_package(*args, **kwargs):
        seen.append(("package", dict(kwargs.get("inductor_configs"))))
        return package(*args, **kwargs)

    monkeypatch.setattr(torch._inductor, "standalone_compile", spy_standalone)
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", spy_package)
    x = torch.rand(5, 3)
    for f in (Traced(_leader_broadcast, "test.compile"), Traced(_leader_broadcast, "t", key="k")):
        for got, want in zip(f(x), _leader_broadcast(x), strict=True):
            torch.testing.assert_close(got, want)
        assert f.traces == 1 and not f.fell_back
    assert seen == [("in process", False), ("package", opts)]
    assert config.cpp.enable_loop_tail_vec  # the setting is not left behind
