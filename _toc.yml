# Table of contents: chapters in reading order.
format: jb-book
root: book/intro
parts:
  - caption: Data and templates
    chapters:
      - file: book/01_synthetic_ccta
      - file: book/02_priors
      - file: book/03_ray_casting
  - caption: Networks on the template
    chapters:
      - file: book/04_ray_encoders
      - file: book/05_message_passing
      - file: book/06_gauge_equivariance
      - file: book/07_multiresolution
  - caption: Pretraining
    chapters:
      - file: book/08_spherical_mae
  - caption: One-shot meshing
    chapters:
      - file: book/09_measuring
      - file: book/10_one_shot_pericardium
      - file: book/11_one_shot_lv_myo
      - file: book/13_one_shot_lumen
      - file: book/12_your_own_data
  - caption: Reference
    chapters:
      - file: book/reference/chapters
      - file: book/reference/api
      - file: book/reference/glossary
      - file: book/reference/bibliography
  - caption: For authors
    chapters:
      - file: book/CONTRIBUTING
