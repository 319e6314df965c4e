# The documentation site: `mkdocs build --strict -f docs/mkdocs.yml` (needs `pip install -e ".[docs]"`);
# `mkdocs serve -f docs/mkdocs.yml` to read it locally. The config reference is generated from the
# config dataclasses by hooks.py, the API reference from the docstrings by mkdocstrings.
site_name: es_ray
site_description: Canonical and OpenAI Evolution Strategies on Ray, after Chrabaszcz, Loshchilov & Hutter (IJCAI 2018)
docs_dir: pages
site_dir: ../site
strict: true
validation:  # every broken link or anchor fails the strict build
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
hooks:
  - hooks.py
extra_css:
  - stylesheets/extra.css
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [..]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 3
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - How es_ray works: architecture.md
  - Guides:
      - Atari (the paper's protocol): atari.md
      - Continuous control: continuous-control.md
      - Strategies: strategies.md
      - Running, resuming, forking: running.md
      - Evaluating and comparing: comparing.md
      - Writing plug-ins: plugins.md
      - Scaling out (cluster, Tune, PBT): scaling-out.md
      - Scaling in workers: scaling.md
      - Large models: large-models.md
      - Low-rank lockstep: lockstep.md
      - Performance: performance.md
  - Results:
      - Results: results.md
      - CartPole timings: results-cartpole.md
      - ES against GRPO (Countdown): es-vs-grpo.md
  - Reference:
      - Config keys: reference/config.md
      - Python API: reference/api.md
# What was tried and dropped: built and linked from the home page's last line, not in the navigation.
not_in_nav: |
  /lab/*.md
