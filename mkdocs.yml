# The documentation site: `.venv/bin/mkdocs serve` to read it locally, `.venv/bin/mkdocs build --strict`
# to check it (tests/test_docs.py runs the strict build). Pages live in docs/, the API reference is
# generated from the docstrings by mkdocstrings (static analysis: nothing is imported or compiled).
site_name: precrash
site_description: Radar pre-crash safety toolkit - FMCW radar simulation, perception and closed-loop restraint-activation environments
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      # the README is the one home of the quickstart and the two commands; the docs include its marked sections
      base_path: ["."]
      check_paths: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            members_order: source
            heading_level: 2
            merge_init_into_class: true
            separate_signature: false
            show_signature_annotations: true
            filters: ["!^_"]

validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Overview: index.md
  - Environments: environments.md
  - Configuration reference: configuration.md
  - Perception:
      - Radar simulator: radar.md
      - Recorded datasets: datasets.md
      - Micro-Doppler analysis: microdoppler.md
      - Tracking: tracking.md
      - ComplexYOLO detector: detector.md
      - Training the detector: detector-training.md
  - Policies and RL: policies.md
  - Time-to-trigger study: study.md
  - Results:
      - measurements/index.md
      - Closed loop (TTC rule): measurements/closed-loop.md
      - Radar statistics: measurements/radar.md
      - Micro-Doppler: measurements/microdoppler.md
      - Tracking: measurements/tracking.md
      - Detector: measurements/detector.md
      - Learned policies: measurements/policies.md
      - Learned policies, fresh seeds: measurements/policies-fresh.md
      - Time-to-trigger study: measurements/study.md
      - Operating curves: measurements/curves.md
  - Performance: performance.md
  - Architecture: architecture.md
  - API reference:
      - api/index.md
      - perception:
          - Core types and sensors: api/perception/core.md
          - Radar: api/perception/radar.md
          - Micro-Doppler and clustering: api/perception/microdoppler.md
          - Tracking: api/perception/tracking.md
          - ComplexYOLO: api/perception/complexyolo.md
          - Evaluation and datasets: api/perception/evaluation.md
      - precrash_env: api/precrash_env.md
      - policies: api/policies.md
