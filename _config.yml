# Jupyter Book v1 configuration for "World of Forms, taught".
# Build with `make book` (it executes every chapter once with nbmake, then renders strictly).
title: "World of Forms, taught"
author: "the wof-teach authors"
copyright: "2026"
logo: ""
only_build_toc_files: true
exclude_patterns: ["_build", "_book_stage", ".venv", "tools", "tests", "bench", "README.md", "**.ipynb_checkpoints", "book/widgets_static"]

execute:
  # `jupyter-book build .` alone executes the chapters itself; `make book` stages an
  # executed copy and renders it with execution off (tools/book.py).
  execute_notebooks: force
  timeout: 600
  allow_errors: false

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  use_download_button: true
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: jupyterlab
  thebe: false
  binderhub_url: ""
  colab_url: ""
  jupyterhub_url: ""

parse:
  myst_enable_extensions:
    - amsmath
    - dollarmath
    - colon_fence
    - deflist
    - html_image
    - substitution

latex:
  latex_documents:
    targetname: wof-teach.tex

bibtex_bibfiles:
  - book/references.bib

sphinx:
  local_extensions:
    offline_assets: book/_ext
    api_docstrings: book/_ext      # the API reference: autodoc + napoleon, docstrings shown as written
  extra_extensions:
    - sphinx_exercise
    - sphinx_togglebutton
  config:
    bibtex_reference_style: author_year     # {cite:t} -> "He et al. (2022)"
    autodoc_member_order: bysource
    autodoc_typehints: signature
    # Offline there is no intersphinx: numpy/torch classes in signatures, and napoleon's reading of
    # "(V, 3) float64" shape notes as types, cannot resolve. Class links are not checked; every
    # other reference (pages, labels, citations, glossary terms) still is (-n).
    nitpick_ignore_regex: [["py:class", ".*"]]
    # Everything a page needs is served from the book itself (no CDN): see tools/book_static/.
    html_static_path: ["book/widgets_static"]
    mathjax_path: "mathjax/tex-svg.js"
    nb_ipywidgets_js:
      require.js: {}
      config.js: {}
      embed-amd.js:
        data-jupyter-widgets-cdn: "about:blank/"
    # stderr in a page is noise: make it a warning, which the strict build turns into an error.
    nb_output_stderr: warn
    # A cell's Markdown output (IPython.display.Markdown) is read as GitHub markdown, so that its
    # tables render as tables (the default, CommonMark, has none: chapter 01's HU table came out
    # as pipes).
    nb_render_markdown_format: gfm
    nb_merge_streams: true
    html_show_sourcelink: false
    html_context:
      default_mode: light  # unset, the theme logs "invalid theme mode" on every page
