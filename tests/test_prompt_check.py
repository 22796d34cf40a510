"""Templates checked before the first request: ``prompts check`` names each syntax error, undefined
variable, render error and output-declaration problem with file and line, and ``eval`` runs the same
check first, exiting 2 before it asks the model anything."""

from __future__ import annotations

from pathlib import Path

from _openai_server import OpenAIServer, reply
from _tiny_dataset import write_tiny_dataset
from click.testing import CliRunner

from msgnav_replay.cli import main
from msgnav_replay.config import PromptConfig
from msgnav_replay.questions import check_question_templates, synthetic_variables
from msgnav_replay.templates import BUNDLED_TEMPLATES_DIR

DECLARED = "{#- output:\n  format: bundled\n-#}\n"


def bundled(name: str) -> str:
    return (BUNDLED_TEMPLATES_DIR / f"{name}.j2").read_text()


def folder_with(tmp_path: Path, name: str, text: str) -> Path:
    folder = tmp_path / "variant"
    folder.mkdir(exist_ok=True)
    (folder / f"{name}.j2").write_text(text)
    return folder


def check(folder: Path):
    return CliRunner().invoke(main, ["prompts", "check", "--prompts", str(folder)], catch_exceptions=False)


def test_the_bundled_templates_pass_without_a_warning():
    assert check_question_templates(PromptConfig()) == []


def test_an_undefined_variable_is_named_with_its_file_and_line(tmp_path):
    # line 1-3: the declaration, line 4: fine, line 5: the undefined variable
    folder = folder_with(tmp_path, "verify", DECLARED + "Target: {{ goal.text }}\nSay {{ answer_word }}\n")
    result = check(folder)
    assert result.exit_code == 2
    assert f"{folder / 'verify.j2'}:5: error: undefined variable 'answer_word'" in result.output


def test_an_attribute_no_variable_has_is_a_render_error_at_its_line(tmp_path):
    folder = folder_with(tmp_path, "verify", DECLARED + "\n{{ goal.txt }}\n")
    result = check(folder)
    assert result.exit_code == 2
    assert f"{folder / 'verify.j2'}:5: error: 'dict object' has no attribute 'txt'" in result.output


def test_a_syntax_error_is_named_with_its_line(tmp_path):
    folder = folder_with(tmp_path, "find_target", DECLARED + "{% if goal.text %}\nno end\n")
    result = check(folder)
    assert result.exit_code == 2
    assert f"{folder / 'find_target.j2'}:" in result.output and "syntax error" in result.output


def test_a_missing_declaration_is_a_warning_and_the_bundled_format_is_used(tmp_path):
    text = bundled("verify").split("-#}\n", 1)[1]  # the bundled template without its declaration
    result = check(folder_with(tmp_path, "verify", text))
    assert result.exit_code == 0, result.output
    assert "verify.j2:1: warning: no output declaration" in result.output


def test_declarations_that_cannot_be_read_are_errors_at_their_line(tmp_path):
    body = bundled("find_target").split("-#}\n", 1)[1]
    unknown = "\n{#- output:\n  format: xml\n-#}\n" + body  # starts on line 2
    result = check(folder_with(tmp_path, "find_target", unknown))
    assert result.exit_code == 2
    assert "find_target.j2:2: error: output declaration: format 'xml' is not one of" in result.output
    lacking = (
        "{#- output:\n  format: json\n  schema: {type: object, properties: {target: {type: integer}}}\n-#}\n"
    )
    result = check(folder_with(tmp_path, "find_target", lacking + body))
    assert result.exit_code == 2
    assert "lacks the field(s) object_id the 'find_target' decision needs" in result.output
    bad_regex = "{#- output:\n  format: regex\n  pattern: 'Object (\\d+'\n-#}\n"
    result = check(folder_with(tmp_path, "find_target", bad_regex + body))
    assert result.exit_code == 2
    assert "pattern is not a regular expression" in result.output


def test_synthetic_variables_have_the_keys_the_agent_passes():
    # the keys the decision step passes (agent.py: kss_prompt, find_target_prompt, explore_prompt,
    # verify_prompt); a new variable must be added to the synthetic sets too
    expected = {
        "kss_select": {"goal", "objects", "relations", "top_k"},
        "find_target": {
            "goal",
            "objects",
            "images",
            "edges",
            "relations",
            "views",
            "memory",
            "allow_new_category",
            "step",
        },
        "explore_frontier": {"goal", "frontiers", "memory"},
        "verify": {"goal", "candidate", "views", "views_source"},
    }
    for template, keys in expected.items():
        assert all(set(v) == keys for v in synthetic_variables(template)), template


def test_eval_exits_2_before_any_request_on_an_undefined_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    dataset = write_tiny_dataset(tmp_path / "ds")
    folder = folder_with(tmp_path, "find_target", DECLARED + "{{ goal.text }} {{ objectz }}\n")
    with OpenAIServer(default=reply("Object 1")) as server:
        args = ["eval", str(dataset), "--out", str(tmp_path / "run"), "--quiet", "--prompts", str(folder)]
        args += ["--model", "openai/scripted-vlm", "--api-base", server.base_url]
        result = CliRunner().invoke(main, args, catch_exceptions=False)
        assert result.exit_code == 2, result.output
        assert f"{folder / 'find_target.j2'}:4: error: undefined variable 'objectz'" in result.output
        assert "no request was sent" in result.output
        assert server.request_count == 0 and server.model_list_requests == 0
    assert not (tmp_path / "run").exists()
