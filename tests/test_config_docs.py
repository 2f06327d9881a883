"""`mdda config` documents every field of every registered policy, each with its own doc."""

from __future__ import annotations

import dataclasses
import json
import re

import pytest

from maniskill_dda.cli import field_doc, main
from maniskill_dda.policies.base import POLICIES, make_configs


@pytest.mark.parametrize("policy", sorted(POLICIES))
def test_every_field_of_every_policy_is_documented(policy, capsys):
    main(["config", "--policy", policy])
    table = capsys.readouterr().out
    undocumented = [line.split()[0] for line in table.splitlines() if "(not documented)" in line]
    assert not undocumented, f"{policy}: {undocumented}"
    main(["config", "--policy", policy, "--json"])
    rows = json.loads(capsys.readouterr().out)
    policy_config, train_config = make_configs(policy)
    assert {r["field"] for r in rows} == {f.name for c in (policy_config, train_config) for f in dataclasses.fields(c)}
    assert [r["field"] for r in rows if not r["doc"].strip()] == []


@pytest.mark.parametrize("name", ["workspace_mask", "token_colour", "fine_context_tokens"])
def test_act3d_scene_fields_have_their_own_doc_not_the_paragraph(name):
    cls = POLICIES["act3d"].config_cls
    fields = [f.name for f in dataclasses.fields(cls)]
    doc = field_doc(cls, name)
    assert doc, name
    others = [f for f in fields if f != name and re.search(rf"\b{f}\b", doc)]
    assert not others, f"{name}'s doc names other fields {others}: {doc!r}"
    assert all(field_doc(cls, f) != doc for f in fields if f != name), doc
    assert not doc.startswith(("Scene:", "Ghost points:")) and len(doc) < 200, doc
