site_name: wristctl
site_description: Teleoperation control of a miniature parallel continuum wrist for endoscopic surgery
docs_dir: docs
# `make docs` builds the site into build/site; tests/unit/test_docs.py builds it with --strict.
site_dir: build/site
strict: true
# pages link to each other as files, so the built site also reads from the disk without a server
use_directory_urls: false
exclude_docs: |
  /hooks/
hooks:
  - docs/hooks/cli_reference.py
  - docs/hooks/every_page.py  # a page the nav below does not name goes under "More pages"

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.suggest
    - search.highlight
    - content.code.copy

plugins:
  - search

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite

# A link to a missing page or heading fails the strict build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Set-up, layout and configuration: setup.md
  - Guides:
      - Operating the wrist:
          - Running the controller: running.md
          - Launching a rig from one file: launch.md
          - The operator's consoles: operator.md
          - The web console: console.md
          - The keyboard console: keyboard.md
          - Teleoperation and master devices: teleop.md
          - Safety: safety.md
      - Research:
          - Scenarios and sweeps: scenario-runs.md
          - Scenario runs: scenarios.md
          - How to add a scenario: howto-scenario.md
          - Simulated time: simtime.md
          - Recordings and Foxglove: foxglove.md
          - Recording, replay and the live view: recording.md
          - The kinematic model and the twin: kinematics.md
      - Integration:
          - Motor backends and CANopen drives: drives.md
          - "CANopen: the standards, read": canopen.md
          - How to write a motor backend: howto-backend.md
          - How to add a master device: howto-device.md
          - The secured profile: secured.md
          - "Looking at the wire: topic, status, config dump": introspection.md
      - Client authors:
          - The client library: client.md
  - Reference:
      - Command line: cli.md
      - Configuration: configuration.md
      - Scenario file format: scenario-format.md
      - Wire protocol: protocol.md
      - Kinematic model: model.md
  - Performance: performance.md
