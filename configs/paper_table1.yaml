# The 20 published cases of Abdel-Aziz (1982), Tables 1-3, reconstructed in docs/paper_cases.md.
# Object frame: X along the base, Y depth (stations at Y0 > 0, planes at Y = 0, 2, 3 m), Z up; metres.
# The printed formats (80 x 60 and 117 x 90 mm) are the camera presets; every case overrides the covered film
# area with the long side in both directions, the coverage that reproduces the published point counts.
# `published:` holds the paper's figures for comparison only; nothing in it is used as a result.
name: paper_table1
image_sigma_um: 5.0
simulation:
  trials: 10000
  seed: 1982
test_object:
  planes_y_m: [0, 2, 3]
  x_m: {start: 0, stop: 24, step: 1}
  z_m: {start: 0, stop: 14, step: 2}
  target_diameter_m: 0.2
cases:
  - name: "1"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [-1, 45, 2]
      - position_m: [25, 45, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [200, 185, 181]
      coverage_m: {H1B: null, H2B: 25, V1B: -2, V2B: 12}
      sim_mm: [1.7, 5.0, 1.8]
      pro_mm: [1.7, 5.1, 1.7]
      pre_mm: [2.2, 5.1, 2.2]
  - name: "2"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [1, 40, 2]
      - position_m: [23, 40, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [200, 168, 168]
      coverage_m: {H1B: -1, H2B: 23, V1B: -2, V2B: 12}
      sim_mm: [1.6, 4.6, 1.6]
      pro_mm: [1.6, 4.6, 1.6]
      pre_mm: [1.9, 4.7, 1.9]
  - name: "3"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [4, 35, 2]
      - position_m: [20, 35, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [200, 168, 168]
      coverage_m: {H1B: -4, H2B: 20, V1B: -2, V2B: 12}
      sim_mm: [1.6, 4.8, 1.6]
      pro_mm: [1.5, 4.9, 1.5]
      pre_mm: [1.7, 4.9, 1.7]
  - name: "4"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [7, 30, 2]
      - position_m: [17, 30, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [200, 184, 168]
      coverage_m: {H1B: -7, H2B: 17, V1B: -2, V2B: 12}
      sim_mm: [1.7, 5.6, 1.7]
      pro_mm: [1.6, 5.7, 1.6]
      pre_mm: [1.4, 5.7, 1.4]
  - name: "5"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [11, 22.6, 2]
      - position_m: [13, 22.6, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [184, 147, 147]
      coverage_m: {H1B: -10, H2B: 12, V1B: -2, V2B: 12}
      sim_mm: [4.5, 15.6, 4.6]
      pro_mm: [4.5, 15.7, 4.5]
      pre_mm: [1.1, 15.5, 1.1]
      note: >-
        the printed counts repeat those of case 12, and the printed coverage (H1B -10, H2B 12 m) is narrower
        than the 117 mm format gives at Y0 = 22.6 m
  - name: "6"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [10, 25, 2]
      - position_m: [14, 25, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [200, 184, 168]
      coverage_m: {H1B: -10, H2B: 14, V1B: -2, V2B: 12}
      sim_mm: [2.9, 9.5, 2.9]
      pro_mm: [2.8, 9.7, 2.6]
      pre_mm: [1.2, 9.6, 1.2]
  - name: "7"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [0, 25, 2]
      - position_m: [5, 25, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [120, 112, 104]
      coverage_m: {H1B: 0, H2B: 14, V1B: -2, V2B: 12}
      sim_mm: [1.9, 7.6, 2.3]
      pro_mm: [2.0, 7.7, 2.2]
      pre_mm: [1.2, 7.7, 1.2]
  - name: "8"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [5, 25, 2]
      - position_m: [10, 25, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [160, 152, 144]
      coverage_m: {H1B: -5, H2B: 14, V1B: -2, V2B: 12}
      sim_mm: [2.0, 7.7, 2.4]
      pro_mm: [2.0, 7.7, 2.2]
      pre_mm: [1.2, 7.7, 1.2]
  - name: "9"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [8, 25, 2]
      - position_m: [13, 25, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [184, 176, 160]
      coverage_m: {H1B: -8, H2B: 14, V1B: -2, V2B: 12}
      sim_mm: [2.1, 7.6, 2.4]
      pro_mm: [2.1, 7.7, 2.2]
      pre_mm: [1.2, 7.7, 1.2]
  - name: "10"
    camera: P-31
    coverage_mm: [117, 117]
    stations:
      - position_m: [10, 25, 2]
      - position_m: [15, 25, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 2
      n_points: [200, 169, 160]
      coverage_m: {H1B: -9, H2B: 14, V1B: -2, V2B: 12}
      sim_mm: [2.2, 7.6, 2.4]
      pro_mm: [2.2, 7.7, 2.2]
      pre_mm: [1.2, 7.7, 1.2]
  - name: "11"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [11.4, 25, 2]
      - position_m: [12.6, 25, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [200, 200, 200]
      coverage_m: {H1B: -11.4, H2B: 12.6, V1B: -2, V2B: 12}
      sim_mm: [15.2, 49.5, 15.2]
      pro_mm: [14.0, 50.1, 12.9]
      pre_mm: [1.8, 50.1, 1.8]
  - name: "12"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [11.4, 20, 2]
      - position_m: [12.6, 20, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [184, 147, 147]
      coverage_m: {H1B: -10.4, H2B: 11.6, V1B: -2, V2B: 12}
      sim_mm: [10.1, 30.4, 10.1]
      pro_mm: [10.0, 31.4, 10.0]
      pre_mm: [1.4, 30.9, 1.4]
  - name: "13"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [11.4, 15, 2]
      - position_m: [12.6, 15, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [102, 90, 65]
      coverage_m: {H1B: -7.4, H2B: 8.6, V1B: -2, V2B: null}
      sim_mm: [6.0, 17.2, 6.0]
      pro_mm: [5.2, 16.9, 4.7]
      pre_mm: [1.0, 16.4, 1.0]
  - name: "14"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [11.4, 10, 2]
      - position_m: [12.6, 10, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [55, 32, 28]
      coverage_m: {H1B: -4.4, H2B: 5.6, V1B: -2, V2B: null}
      sim_mm: [2.4, 6.9, 2.4]
      pro_mm: [2.1, 7.0, 2.1]
      pre_mm: [0.7, 6.4, 0.7]
  - name: "15"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [11.4, 8, 2]
      - position_m: [12.6, 8, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [36, 14, 10]
      coverage_m: {H1B: -3.4, H2B: 4.6, V1B: -2, V2B: null}
      sim_mm: [1.8, 5.3, 1.8]
      pro_mm: [1.4, 4.6, 1.2]
      pre_mm: [0.5, 3.7, 0.5]
  - name: "16"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [11.4, 5, 2]
      - position_m: [12.6, 5, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [10, 3, 1]
      coverage_m: {H1B: -1.4, H2B: 2.6, V1B: null, V2B: null}
      sim_mm: [0.5, 1.8, 0.5]
      pro_mm: [0.5, 2.0, 0.5]
      pre_mm: [0.3, 1.0, 0.3]
  - name: "17"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [0.0, 12, 2]
      - position_m: [1.2, 12, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [40, 35, 24]
      coverage_m: {H1B: 0, H2B: 7, V1B: -2, V2B: null}
      sim_mm: [3.4, 10.2, 3.4]
      pro_mm: [3.0, 10.3, 2.7]
      pre_mm: [0.8, 9.8, 0.8]
  - name: "18"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [3.0, 12, 2]
      - position_m: [4.2, 12, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [55, 49, 37]
      coverage_m: {H1B: -3.4, H2B: 7, V1B: -2, V2B: null}
      sim_mm: [3.3, 11.4, 3.3]
      pro_mm: [2.8, 10.3, 2.7]
      pre_mm: [0.8, 9.8, 0.8]
  - name: "19"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [5.0, 12, 2]
      - position_m: [6.2, 12, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [65, 60, 40]
      coverage_m: {H1B: -5, H2B: 7, V1B: -2, V2B: null}
      sim_mm: [3.1, 9.5, 3.1]
      pro_mm: [3.0, 10.3, 2.7]
      pre_mm: [0.8, 9.8, 0.8]
  - name: "20"
    camera: C-120
    coverage_mm: [80, 80]
    stations:
      - position_m: [8.0, 12, 2]
      - position_m: [9.2, 12, 2]
    published:
      source: Abdel-Aziz 1982, Tables 1 and 3
      n_points: [70, 60, 40]
      coverage_m: {H1B: -6, H2B: 7, V1B: -2, V2B: 6}
      sim_mm: [3.7, 10.4, 3.7]
      pro_mm: [3.3, 10.3, 2.7]
      pre_mm: [0.8, 9.8, 0.8]
