"""Output formats that belong to the prompt: a template declares how its answer is read (bundled, JSON with a
schema, a regular expression's named groups, a chain of thought with a final line), the repair request says
how to answer in the declared format's words, and a run whose answers mostly fail to parse stops with exit 2
naming the template."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from _openai_server import OpenAIServer, Scripted, reply
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.reasoning._parse import declared_parser
from msgnav_replay.templates import BUNDLED_TEMPLATES_DIR, OutputDeclaration

VARIANTS = BUNDLED_TEMPLATES_DIR / "variants"
CONTEXT = {
    "objects": [{"id": 3, "category": "chair"}, {"id": 7, "category": "sofa"}],
    "images": [{"index": 1, "objects": []}],
    "views": [{"index": 2, "objects": []}],
    "allow_new_category": True,
}
SCHEMA = {
    "type": "object",
    "properties": {"object_id": {"type": ["integer", "null"]}},
    "required": ["object_id"],
}


def test_json_fields_become_the_decision_and_are_checked_against_what_was_shown():
    parse = declared_parser("find_target", OutputDeclaration("json", schema=SCHEMA))
    assert parse('Sure:\n```json\n{"object_id": 7}\n```', CONTEXT).decision.object_id == 7
    assert parse('{"object_id": null}', CONTEXT).decision.kind == "continue"
    not_shown = parse('{"object_id": 5}', CONTEXT)
    assert not not_shown.valid and not_shown.problem.startswith("Object 5 is not one of the objects shown")
    assert "answer with one JSON object matching this JSON schema" in not_shown.problem
    wrong_type = parse('{"object_id": "seven"}', CONTEXT)
    assert not wrong_type.valid and "does not fit the schema at object_id" in wrong_type.problem
    assert wrong_type.decision.kind == "continue"  # the bundled fallback


def test_regex_groups_and_the_final_line_read_the_other_questions():
    frontier = declared_parser(
        "explore_frontier", OutputDeclaration("regex", pattern=r"GO (?P<frontier>\d+)")
    )
    context = {"frontiers": [{"index": 1}, {"index": 2}]}
    assert frontier("I pick GO 2 now", context).decision == 2
    missed = frontier("Frontier 2", context)
    assert not missed.valid and missed.decision == 1  # the first listed frontier
    assert missed.problem.endswith(
        r"answer so that the reply matches the regular expression GO (?P<frontier>\d+)"
    )
    verify = declared_parser("verify", OutputDeclaration("final-line", prefix="Answer:"))
    assert verify("No chair in view 1... but view 2 shows it.\nAnswer: Yes", {}).decision is True
    unread = verify("hmm\nAnswer: maybe", {})
    assert not unread.valid
    assert unread.problem.endswith("then a final line: 'Answer:' followed by 'Yes' or 'No' on the first line")


def json_vlm(body: dict) -> Scripted:
    """find_target: a JSON object naming the listed chair or table the target line mentions (a prose
    answer first, when the prompt is asked for the first time, so that one repair is needed); the other
    questions in the bundled format (every listed object, Yes, the first frontier)."""
    messages = body["messages"]
    text = "".join(p.get("text", "") for p in messages[0]["content"])
    if "Select the objects that are most informative" in text:
        return reply("\n".join(re.findall(r"^(\d+): ", text, re.M)) or "none")
    if "do these observations show the target" in text:
        return reply("Yes")
    if "has the target been found" in text:
        target = re.search(r"^Target: (.*)$", text, re.M).group(1)
        category = "table" if "table" in target else "chair"
        listed = [i for i, c in re.findall(r"^Object (\d+): (\w+)", text, re.M) if c == category]
        return reply(json.dumps({"object_id": int(listed[0]) if listed else None, "reason": "seen"}))
    frontiers = re.findall(r"Frontier (\d+)", text) or ["1"]
    return reply(f"Frontier {frontiers[0]}")


def run_eval(dataset: Path, out: Path, server: OpenAIServer, prompts: Path, *extra: str):
    args = ["eval", str(dataset), "--out", str(out), "--cache-dir", str(out.parent / "cache"), "--quiet"]
    args += ["--set", "perception.min_mask_pixels=4", "--set", "graph.dbscan_min_points=2"]
    args += ["--set", "graph.min_points=2", "--model", "openai/scripted-vlm", "--api-base", server.base_url]
    return CliRunner().invoke(main, [*args, "--prompts", str(prompts), *extra], catch_exceptions=False)


def decisions(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "decisions.jsonl").read_text().splitlines()]


@pytest.fixture
def dataset(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    return write_tiny_dataset(tmp_path / "ds")


def test_the_json_variant_parses_every_json_answer_and_repairs_in_its_own_words(dataset, tmp_path):
    with OpenAIServer(script=[], default=json_vlm) as server:
        first_find = {"n": 0}

        def prose_once(body: dict) -> Scripted:
            text = "".join(p.get("text", "") for p in body["messages"][0]["content"])
            if "has the target been found" in text and first_find["n"] == 0:
                first_find["n"] += 1
                return reply("The chair, I think.")
            return json_vlm(body)

        server.reset(default=prose_once)
        result = run_eval(dataset, tmp_path / "run", server, VARIANTS / "json")
        assert result.exit_code == 0, result.output
        repairs = [b for b in server.bodies if len(b["messages"]) == 3]
    finds = [d for d in decisions(tmp_path / "run") if d["template"] == "find_target"]
    assert finds and all(d["valid"] for d in finds)
    assert sum(d["raw_reply"].startswith("The chair, I think.\n[repair]\n") for d in finds) == 1
    assert len(repairs) == 1
    repair_text = repairs[0]["messages"][2]["content"]
    assert (
        "the answer holds no JSON object; answer with one JSON object matching this JSON schema"
        in repair_text
    )
    assert any(d["decision"] and d["decision"]["kind"] == "object" for d in finds)


def test_the_json_variant_without_its_declaration_stops_the_run_naming_the_template(dataset, tmp_path):
    undeclared = tmp_path / "undeclared"
    undeclared.mkdir()
    text = (VARIANTS / "json" / "find_target.j2").read_text()
    (undeclared / "find_target.j2").write_text(text.split("-#}\n", 1)[1])  # the declaration removed
    with OpenAIServer(default=json_vlm) as server:
        result = run_eval(
            dataset, tmp_path / "run", server, undeclared, "--set", "vlm.invalid_rate_min_calls=2"
        )
    assert result.exit_code == 2, result.output
    assert "template 'find_target':" in result.output and "vlm.max_invalid_rate 20%" in result.output
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["status"] == "stopped" and "find_target" in manifest["stop_reason"]
    assert list((tmp_path / "run" / "episodes").glob("*.json")), "the finished episode is kept"
