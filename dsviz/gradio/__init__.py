"""Gradio: the `dsviz demo` page, rendering `dsviz.products`.

    page.py   DemoApp: analyse (frames -> products), the page's layout and callbacks
    io.py     what the page needs besides Gradio: uploads, field parsing, workspace, examples, .glb
"""
