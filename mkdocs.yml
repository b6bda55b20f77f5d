# The documentation site: `cargo xtask docs` builds it with --strict into target/site (a broken
# link, a missing page or an unresolved API reference is an error). Pages are docs/; the Python
# API reference is read by mkdocstrings from the package's sources and stubs, without importing it.
site_name: bppo
site_description: Bounded-action PPO with latent or executed entropy, and the policy-geometry diagnostics
docs_dir: docs
site_dir: target/site
use_directory_urls: false
theme:
  name: readthedocs
  navigation_depth: 3
extra_css:
  - extra.css
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
strict: true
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
nav:
  - Home: index.md
  - Evaluation and the four cells: evaluation.md
  - Result schemas: eval-schema.md
  - Seeds: seeds.md
  - Gymnasium tasks: gym.md
  - The MyoLeg task: myoleg.md
  - The H(a) estimator self-check: entropy-check.md
  - Results:
      - results/index.md
      - MyoLeg toward 10M steps: results/myoleg-10m.md
      - Dog-Stand under two MuJoCo releases: results/dog-mujoco-versions.md
      - SB3 under H(u) / none / H(a): results/sb3-conditions.md
  - Python API:
      - bppo: api/bppo.md
      - bppo.adapters: api/adapters.md
      - bppo.envs: api/envs.md
      - bppo.torch: api/torch.md
      - bppo.sb3: api/sb3.md
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [crates/bppo-py/python]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
