# The documentation site: mkdocs build --strict (scripts/test.sh runs it) writes it to build/site;
# mkdocs serve shows it at http://127.0.0.1:8000 while you edit. Needs the docs extra:
# pip install -e '.[docs]' (MkDocs, Material for MkDocs, mkdocstrings).
site_name: HULA
site_description: Robots that learn when to ask a human for help
site_dir: build/site
docs_dir: docs
strict: true
# README.md is the front page (docs/hooks/front_page.py adds it as index.md).
hooks:
  - docs/hooks/front_page.py
  - docs/hooks/command_help.py
# The hooks are code, not pages.
exclude_docs: |
  hooks/
watch:
  - README.md
  - envs/hula_envs
  - clients/hula_client
  - hula_service
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - content.code.copy
    - search.suggest
    - toc.follow
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: light mode

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [envs, clients, .]
          options:
            extensions:
              - docs/hooks/griffe_sphinx_roles.py
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - The service API: service.md
      - Security and limits: security.md
      - Human experts: experts.md
      - The client and hula-robot: client.md
      - Settings: settings.md
      - Deployment: deployment.md
      - The environments: environments.md
      - Training and evaluating: training.md
      - How it learns the variance: learning.md
      - Continuous actions: continuous.md
      - Reproducing the paper: reproduction.md
      - Benchmarks: benchmarks.md
      - Architecture: architecture.md
      - Development: development.md
  - Reference:
      - hula_envs: reference/hula_envs.md
      - hula_client: reference/hula_client.md
      - hula_service: reference/hula_service.md
      - The commands: reference/commands.md
  - Results:
      - The paper's experiments: reproduction/report.md
      - MiniGrid LavaGap: minigrid/minigrid.md
      - MiniGrid LavaCrossing: minigrid/lavacrossing/minigrid.md
      - Learner benchmark: benchmarks/learner.md
      - Continuous-actions benchmark: benchmarks/continuous.md
  - Changelog: changelog.md
