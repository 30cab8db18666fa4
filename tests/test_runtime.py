"""Process-wide options an application opts into (`jaxwork.runtime`): where the compilation cache goes."""

import jax

from jaxwork import runtime


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXWORK_CACHE", str(tmp_path / "here"))
    assert runtime.default_cache_dir() == tmp_path / "here"
    for off in ("off", "0", "", "No"):
        monkeypatch.setenv("JAXWORK_CACHE", off)
        assert runtime.default_cache_dir() is None
        assert runtime.use_compilation_cache() is None
    monkeypatch.delenv("JAXWORK_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert runtime.default_cache_dir() == tmp_path / "xdg" / "jaxwork" / "xla"


def test_turning_the_cache_on_sets_jax_and_makes_the_folder(tmp_path):
    before = {name: getattr(jax.config, name) for name in (
        "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
        "jax_persistent_cache_min_entry_size_bytes")}
    try:
        folder = runtime.use_compilation_cache(tmp_path / "cache")
        assert folder == tmp_path / "cache" and folder.is_dir()
        assert jax.config.jax_compilation_cache_dir == str(folder)
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
    finally:
        for name, value in before.items():
            jax.config.update(name, value)
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert runtime.use_compilation_cache(blocked / "cache") is None  # cannot be made: compile as usual


def test_importing_jaxwork_leaves_the_jax_backend_unstarted():
    """So that an application can still choose the platform (``jax_platforms``, the benchmarks' ``--device``)
    after ``import jaxwork``: no module may make an array at import."""
    import subprocess
    import sys

    code = "import jaxwork\nfrom jax._src import xla_bridge\nprint(bool(xla_bridge._backends))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
