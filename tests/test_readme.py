"""The documentation holds: the README is a landing page of at most 10 KB whose quickstart runs, the
policy example of docs/adding-a-policy.md passes the policy contract, and every local link resolves."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from maniskill_dda.evaluation import validate_result

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
MAX_README_BYTES = 10 * 1024
PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```$", flags=re.S | re.M)


def _python_blocks(path: Path) -> list[str]:
    """The fenced ```python blocks of a markdown file, in order."""
    return PYTHON_BLOCK.findall(path.read_text())


def _quickstart() -> str:
    """The one python block under the README's `## Quickstart` heading."""
    text = README.read_text()
    start = text.index("\n## Quickstart\n")
    end = text.find("\n## ", start + 1)
    blocks = PYTHON_BLOCK.findall(text[start:end if end > 0 else None])
    assert len(blocks) == 1, "the Quickstart section must hold exactly one ```python block"
    return blocks[0]


def test_the_readme_is_a_landing_page_of_at_most_10_kb():
    size = len(README.read_bytes())
    assert size <= MAX_README_BYTES, f"README.md is {size} bytes; move detail to docs/ (at most {MAX_README_BYTES})"
    headings = [line for line in README.read_text().splitlines() if line.startswith("## ")]
    assert headings == ["## Two commands", "## Quickstart", "## Results", "## Documentation"], headings
    code = [line for line in _quickstart().splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert len(code) <= 20, f"the quickstart has {len(code)} lines of code; keep it to about 15"


@pytest.mark.slow
def test_the_readme_quickstart_runs(tmp_path):
    """The quickstart, run as a user would from a checkout (its relative paths resolve as from the root),
    acts once and leaves a valid one-episode result of the committed checkpoint."""
    (tmp_path / "leaderboard").symlink_to(ROOT / "leaderboard")  # what it reads; what it writes lands in tmp_path
    script = tmp_path / "quickstart.py"
    script.write_text(_quickstart())
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    env.pop("MDDA_IMPORT", None)
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    result_path = tmp_path / "runs" / "quickstart.json"
    result = validate_result(result_path)
    (episode,) = result["episodes"]
    assert episode["task"] == "RLB-OpenDrawer-v1" and episode["seed"] == 1_000_000
    assert (result["settings"]["sampler"], result["settings"]["steps"]) == ("ddim", 10)
    stats = json.loads((ROOT / "leaderboard/checkpoints/3dda_cpu_foundation/best/stats.json").read_text())
    assert (result["policy"]["name"], result["policy"]["preset"]) == ("3dda", "cpu")
    assert result["policy"]["trained_tasks"] == stats["tasks"]  # the committed checkpoint's policy
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    # the action printed: an instruction, a position and a unit wxyz quaternion
    action = next(line for line in lines if " -> " in line)
    instruction, printed = action.split(" -> ", 1)
    numbers = [float(x) for x in re.findall(r"-?\d+\.\d*(?:e[-+]?\d+)?", printed)]
    assert instruction and len(numbers) == 7 and abs(sum(q * q for q in numbers[3:]) - 1) < 0.01, action
    assert printed.split()[-1] in ("True", "False")
    # the evaluation printed what its result file holds
    assert lines[-1] == f"{result['summary']['mean_success']} {episode['instruction']}"


def _reach_module():
    """docs/adding-a-policy.md's example, imported as the module `reach_policy` (it registers `reach`)."""
    (block,) = [b for b in _python_blocks(ROOT / "docs" / "adding-a-policy.md") if "@register_policy" in b]
    spec = importlib.util.spec_from_loader("reach_policy", loader=None)
    module = importlib.util.module_from_spec(spec)
    sys.modules["reach_policy"] = module
    exec(compile(block, "docs/adding-a-policy.md", "exec"), module.__dict__)  # noqa: S102  (the documented code)
    return module


def test_the_documented_policy_passes_the_policy_contract(tmp_path):
    """The example of docs/adding-a-policy.md registers, and every preset builds, trains a step, acts in world
    coordinates with unit wxyz quaternions, round-trips a checkpoint and rejects unknown keys: the checks
    tests/test_policy_contract.py makes of every shipped policy."""
    import test_policy_contract as contract

    from maniskill_dda.policies.base import POLICIES, make_configs

    module = _reach_module()
    entry = POLICIES["reach"]
    assert entry.policy_cls is module.ReachPolicy and entry.config_cls is module.ReachConfig
    assert sorted(entry.presets) == ["cpu", "paper"]
    for preset in entry.presets:
        contract.test_unknown_config_key_is_a_clear_error("reach", preset)
        contract.test_policy_trains_saves_loads_and_acts("reach", preset, tmp_path / preset)
    # a preset's training key reaches the TrainConfig, not the policy config
    config, train = make_configs("reach", "paper")
    assert train.batch_size == 64 and not hasattr(config, "batch_size") and config.hidden == 256
    with pytest.raises(ValueError, match="config.hidden must be >= 1"):
        make_configs("reach", "cpu", hidden=0)


def _local_links(path: Path) -> list[str]:
    """The relative link targets of a markdown file (no URLs, no in-page anchors), without their anchors."""
    targets = re.findall(r"\]\(([^)\s]+)\)", path.read_text())
    return [t.split("#", 1)[0] for t in targets if not re.match(r"[a-z]+:", t) and not t.startswith("#")]


@pytest.mark.parametrize("doc", [README, ROOT / "leaderboard" / "README.md", *DOCS],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_every_local_link_of_the_docs_resolves(doc):
    missing = [t for t in _local_links(doc) if not (doc.parent / t).exists()]
    assert not missing, f"{doc.relative_to(ROOT)} links to missing files: {missing}"
