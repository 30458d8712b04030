"""The public surface: ``csfilter.__all__`` is complete and sorted."""

from __future__ import annotations

import inspect

import csfilter


def test_all_is_sorted_and_complete() -> None:
    # isort-style order (ruff RUF022): CONSTANTS, then Classes, then functions, each alphabetical
    def group(s: str) -> tuple[int, str]:
        return (0 if s.isupper() else 1 if s[0].isupper() else 2, s)

    assert csfilter.__all__ == sorted(csfilter.__all__, key=group)
    public = {name for name, obj in vars(csfilter).items() if not name.startswith("_") and not inspect.ismodule(obj)}
    assert public <= set(csfilter.__all__), public - set(csfilter.__all__)
    for name in csfilter.__all__:
        assert hasattr(csfilter, name), name


def test_library_example_from_the_readme() -> None:
    cfg = csfilter.RunConfig.from_dict(
        {
            "preset": "virtual",
            "filters": ["nipf", "nspf"],
            "models": ["rigid"],
            "trials": 3,
            "seed": 1,
            "params": {"steps": 300},
        }
    )
    result = csfilter.run(cfg)
    conf = result.metrics[("nipf", "rigid")]["post_confidence"]
    assert conf.shape == (3,) and (conf > 0.5).all()
