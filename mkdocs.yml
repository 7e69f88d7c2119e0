# The documentation site: `mkdocs build --strict` (the docs extra; tests/test_docs.py runs it in CI).
# Pages are in docs/; docs/hooks.py adds at build time what is not written by hand: the CLI
# reference rendered from the Typer app, and benchmarks/results/ mirrored under recorded/.
site_name: mpcq
site_description: Model predictive control of neuromimetic quantised systems
docs_dir: docs
strict: true
exclude_docs: |
  hooks.py
  griffe_roles.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/weather-sunny
        name: Light mode

hooks:
  - docs/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      # schema READMEs are included from where they live, so there is one copy of each
      base_path: [!relative $config_dir]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_roles.py:SphinxRoles
            docstring_style: numpy
            docstring_section_style: table
            filters: public
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            show_symbol_type_heading: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Design: design.md
  - Tasks:
      - Datasets: datasets.md
      - Surrogates: surrogates.md
      - DQN: dqn.md
      - Transfer: transfer.md
      - Bench: bench.md
      - Deployment: deployment.md
      - Scale-out with Dask: scale-out.md
      - General class and npc-drive: general-class.md
      - Models that move (pmsm-drive, gym-electric-motor): models-that-move.md
      - Output feedback (observers): output-feedback.md
  - Results:
      - results.md
      - Recorded reports:
          - Bench, N = 1..10: recorded/bench/bench.md
          - Bench, N = 3 (Quickstart): recorded/bench-N3/bench.md
          - Exact solvers: recorded/exact_solvers.md
          - Surrogate targets: recorded/surrogate_targets.md
          - Surrogate evaluation, N = 3: recorded/paper-N3-default/report.md
          - DQN targets: recorded/dqn_targets.md
          - Reproduction of the paper: recorded/reproduce/report.md
          - npc-drive: recorded/npc_drive.md
          - Deployment (C code generation, exported surrogate): recorded/codegen.md
          - Exact at scale: recorded/scale.md
          - Models that move (pmsm-drive, gym-electric-motor): recorded/models_that_move.md
          - A surrogate over the rotor angle (pmsm-drive): recorded/moving_surrogate.md
          - Output feedback (observers): recorded/output_feedback.md
          - Learning where exact is slow (N = 5, many channels): recorded/learning_at_scale.md
          - Learning curve (N = 5, m64): recorded/learning_curve.md
          - Exact with a coupled R (box-bnb): recorded/coupled_exact.md
  - CLI reference: cli.md
  - API reference:
      - api/index.md
      - mpcq: api/mpcq.md
      - mpcq.common: api/common.md
      - mpcq.core: api/core.md
      - mpcq.solvers: api/solvers.md
      - mpcq.loop: api/loop.md
      - mpcq.data: api/data.md
      - mpcq.learn: api/learn.md
      - mpcq.evaluate: api/evaluate.md
      - mpcq.deploy: api/deploy.md
      - mpcq.apps: api/apps.md
