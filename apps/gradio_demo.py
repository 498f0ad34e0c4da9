"""Launcher in the habit of Gradio/Spaces app.py files: `python apps/gradio_demo.py [dsviz demo flags]`.
The page itself lives in dsviz/gradio/page.py."""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dsviz.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["demo"] + sys.argv[1:]))
