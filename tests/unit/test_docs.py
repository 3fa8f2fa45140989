from services.tools import docgen


def test_generated_docs_are_current():
    """docs/configuration.md and protocol.md's field tables come from the code; keep them in step."""
    assert docgen.main(["--check"]) == 0, "run: python -m services.tools.docgen"


def test_protocol_lists_every_message_and_field():
    text = (docgen.DOCS / "protocol.md").read_text()
    from shared import messages as m

    for t in m.MESSAGE_TYPES:
        assert f"### {t.__name__}" in text and t.wire_encoding() in text
    assert "| `assignee` |" in text and "| `free` |" in text
