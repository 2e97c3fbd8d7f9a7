"""Regenerate README's config key table from the schema (`make readme`)."""
import re
from pathlib import Path

from foundation.config import keys_markdown

README = Path(__file__).resolve().parents[1] / "README.md"
PATTERN = re.compile(r"(<!-- keys:begin[^>]*-->\n).*?(<!-- keys:end -->)", re.S)


def render(text: str) -> str:
    return PATTERN.sub(lambda m: m.group(1) + keys_markdown() + "\n" + m.group(2), text)


if __name__ == "__main__":
    README.write_text(render(README.read_text(encoding="utf-8")), encoding="utf-8")
