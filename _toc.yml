# Table of contents: chapters in reading order.
format: jb-book
root: book/intro
parts:
  - caption: Data
    chapters:
      - file: book/01_synthetic_ccta
  - caption: For authors
    chapters:
      - file: book/CONTRIBUTING
