"""The user docs: the README stays short and its Python example runs (it is the example script)."""

import fnmatch
import re
import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _readme_example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) == 1
    return blocks[0]


def test_readme_is_short():
    assert len((ROOT / "README.md").read_bytes()) <= 10 * 1024


def test_readme_example_is_the_example_script():
    script = (ROOT / "examples" / "follow_instruction.py").read_text()
    body = script.split('"""', 2)[2].lstrip("\n")
    assert body == _readme_example()


def test_docs_links_exist():
    for link in re.findall(r"\]\(([^)#]+)\)", (ROOT / "README.md").read_text()):
        assert (ROOT / link).exists(), link


@pytest.mark.slow
def test_example_follows_its_instruction(capsys):
    runpy.run_path(str(ROOT / "examples" / "follow_instruction.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert "planned goal" in out and "success True" in out, out


@pytest.mark.slow
def test_own_task_example_runs_end_to_end(tmp_path, capsys):
    """The guide's example: a GoalEnv of its own, stage 2 with its own actor, stage 1 on its
    places, one instruction planned inside its box (a small budget: it runs, not how well)."""
    example = runpy.run_path(str(ROOT / "examples" / "own_task.py"))
    result = example["main"](1000, tmp_path)
    out = capsys.readouterr().out
    assert "2-d goals" in out and "25-step episodes" in out, out
    assert all(0.0 <= v <= 1.0 for v in result["planned_goal"])


def test_recipe_keys_page_lists_every_key():
    from torchrl_goalmap.config import describe_keys

    page = (ROOT / "docs" / "recipes.md").read_text()
    for line in describe_keys():
        key = line[1:].split("]")[0] if line.startswith("[") else line.split(" = ")[0]
        assert key in page, f"docs/recipes.md misses {key}: regenerate it with goalmap keys"


def benchmarks_index_gaps(index: str, results: Path) -> list[str]:
    r"""Entries of ``results`` (a file's stem, a folder's name) that the index does not cite,
    by name or by a glob it writes (``adapt_*``; a lone ``*``, as in ``g\*``, is no glob)."""
    globs = [w for w in re.findall(r"[\w*]+", index) if "*" in w and w.strip("*")]
    missing = []
    for entry in sorted(results.iterdir()):
        name = entry.name if entry.is_dir() else entry.stem
        cited = re.search(rf"\b{re.escape(name)}\b", index) or any(
            fnmatch.fnmatch(name, g) for g in globs
        )
        if not cited:
            missing.append(entry.name)
    return missing


def test_the_benchmarks_index_is_short_and_cites_every_result(tmp_path):
    index = (ROOT / "benchmarks" / "README.md").read_text()
    assert len(index.encode()) <= 12_000
    assert not (ROOT / "benchmarks" / "HISTORY.md").exists()
    assert benchmarks_index_gaps(index, ROOT / "benchmarks" / "results") == []
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", index):
        assert (ROOT / "benchmarks" / image).exists(), image
    (tmp_path / "uncited.json").write_text("{}")
    (tmp_path / "adapt_x").mkdir()
    assert benchmarks_index_gaps("see adapt_* only", tmp_path) == ["uncited.json"]
    # the real index: its adapt_* cites the folder, nothing in it cites the file
    assert benchmarks_index_gaps(index, tmp_path) == ["uncited.json"]
