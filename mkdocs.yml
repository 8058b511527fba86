# felis's documentation site: `make docs` builds it into site/ (mkdocs build --strict: a broken
# link, a missing page or an API name that does not resolve fails the build).
# MkDocs rather than Sphinx: the pages were already Markdown, read on GitHub as they are; the
# Material theme gives search, navigation and code copying with no templates of our own, and is
# what many Python libraries of the field publish with; mkdocstrings reads the API pages from
# the docstrings and from the compiled core's stub (_core.pyi) without importing anything.
site_name: felis
site_description: Real-time learning of continuous control with actor-critics and experience replay
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - toc.integrate
    - search.highlight
    - content.code.copy
  palette:
    primary: blue grey

extra_css:
  - stylesheets/extra.css

# The settings tables, the presets and each experiment's results are made at build time from
# the code and the committed reports (scripts/docs_hooks.py says how a page asks for them).
hooks:
  - scripts/docs_hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
  # benchmarks' JSON shown as it was committed; a missing file fails the build
  - pymdownx.snippets:
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [python]
          options:
            extensions:
              - scripts/docs_roles.py:RestructuredTextRoles
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]

# The experiments' reports are pages of their own too (linked from the pages that include them).
not_in_nav: |
  results/**/*.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - guide/index.md
      - Training: guide/training.md
      - The two clocks: guide/clocks.md
      - Your own robot: guide/your-robot.md
      - Checkpoints and resuming: guide/checkpoints.md
      - Evaluating, pictures, exporting: guide/evaluation.md
      - Scripting experiments: guide/scripting.md
      - Baselines (SB3, SBX): guide/baselines.md
      - Bad input and faults: guide/troubleshooting.md
      - The environment: envs.md
  - Learners:
      - learners/index.md
      - BAC: learners/bac.md
      - Replaying BAC: learners/replaying-bac.md
      - OLPOMDP: learners/olpomdp.md
      - Replaying QAC: learners/replaying-qac.md
      - SAC, DroQ and CrossQ: learners/sac.md
  - Experiments:
      - Reproducing the paper: reproduction.md
      - Replay that holds: stability.md
      - Baselines side by side: baselines.md
      - The MuJoCo suite: suite.md
      - A robot across a link: robot.md
      - Speed: speed.md
  - API reference:
      - api/index.md
      - Configuration and runs: api/config.md
      - Robots: api/robot.md
      - The compiled core: api/core.md
  - Code layout: layout.md
