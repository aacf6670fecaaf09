# configs/paper_table1.yaml with one image-mode repetition per case: the 20 cases' renders and detections
# once (about 40 min on 2 cores with --workers 2), image mode judged on that single realisation.
# The default `image_repetitions: auto` asks for 104 repetitions over the 20 cases (33 for case 16's 11 points).
base: paper_table1.yaml
name: paper_table1_single
compare:
  image_repetitions: 1
