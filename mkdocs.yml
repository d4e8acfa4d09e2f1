# The documentation site: `make docs` (mkdocs build --strict -d site). Pages are under docs/;
# results/ and agents/designs/ PNGs join the site through docs/hooks.py, and results' Markdown
# through pymdownx.snippets (paths relative to the repository root, where mkdocs runs).
site_name: driveline-gym
site_description: Anti-jerk control of automotive drivelines, a Gymnasium / gRPC benchmark
docs_dir: docs
exclude_docs: |
  hooks.py
  __pycache__/
hooks:
  - docs/hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [py_env/python, agents]
          options:
            docstring_style: sphinx
            allow_inspection: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            show_if_no_docstring: false

nav:
  - Getting started: index.md
  - Tasks: tasks.md
  - Guides:
      - Python environments: environments.md
      - gRPC service: grpc.md
      - Command line: cli.md
      - Controllers and QFT: controllers.md
      - Training RL agents: training.md
      - Scale out on Ray: ray.md
  - Results:
      - Benchmark: benchmark.md
      - The model: model.md
      - Reproducing the paper: paper.md
  - Engineering:
      - Performance: performance.md
      - Performance log: performance-log.md
      - Reliability and security: reliability.md
      - Architecture: architecture.md
  - Reference:
      - Python API: api.md
