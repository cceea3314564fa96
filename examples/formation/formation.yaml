# The formation task of the BITE paper (Kaminka & Frenkel), Fig. 1 and Fig. 2, as reconstructed
# here: the paper's text gives the path 0-1-5-9-13-17-21 and the points, not the figure itself.
# Three robots walk a straight 6 m course (along +x from x = 0): first in a triangle, then in a
# column. Behavior numbers are the paper's (path 0-1-5-9-13-17-21).
#
# Points, as a run meets them (Table II lists them as A-B-C-D-E):
#   A = a  decide   at get_ready (0):    triangle (1) or column (13) first
#   B = b  decide   at search_t (5):     walk now (9) or search again (5)
#   C = d  allocate at walk_t (9):       lead / follow_left / follow_right
#   D = c  decide   at triangle (1):     switch to column (13) or stay in triangle (1)
#   E = e  allocate at line_walk (21):   lead / follow_1 / follow_2
#
# Table II configurations (A-B-C-D-E), all declared below under their numbers:
#   1  SF1-SF1-SF2-SF1-SF2      2, 3  SF1-SF9-SF2-SF1-SF2      4  SF5-SF1-SF2-SF1-SF2
#   5  SF8-SF9-SF3-SF1-SF2      6     SF1-SF7-SF3-SF4-SF6      7  SF5-SF1-SF2-SF5-SF2
# (2 and 3 are the same binding; the paper ran them as separate series.) Configurations "vote"
# and "market" are not in Table II: S1 voting at every choice point, and S2 at both allocations.
mission: formation
doc: Three robots walk 6 m in triangle, then in column formation.

robots:
  - {id: a, color: pink, start: [0, 0, 0]}
  - {id: b, color: blue, start: [0, 600, 0]}
  - {id: c, color: yellow, start: [0, -600, 0]}

facts:
  progress: {type: number, merge: max, doc: "mm covered along the course (the team's furthest)"}
  peers_seen: {type: number, merge: local, doc: "teammates this robot has seen in its current search"}
  formation_error: {type: number, report: true, doc: "mm between this follower and its slot, as it sees it"}
  head_pan: {type: number, merge: local, doc: "this robot's head pan (rad), from its sensors; SF3 exchanges it"}

start: get_ready
default_configuration: "1"

behaviors:
  get_ready:                      # 0
    team: true
    taskwork: formation_tasks:GetReady
    next: [triangle, column]
    decide: {use: SF1, label: a}

  triangle:                       # 1
    team: true
    when: progress < 3000
    until: progress >= 3000
    children: [search_t]
    next: [column, triangle]
    decide: {use: SF1, label: c}
    terminate: S3

  search_t:                       # 5
    team: true
    taskwork: formation_tasks:Search
    until: peers_seen >= 2
    next: [walk_t, search_t]
    decide: {use: SF1, label: b}

  walk_t:                         # 9
    team: true
    when: peers_seen >= 2
    children: [lead_t, follow_left, follow_right]
    allocate: {use: SF2, label: d}

  lead_t:
    taskwork: formation_tasks:Lead
  follow_left:
    taskwork: formation_tasks:Follow
    params: {target: lead_t, behind: 500, left: 500}
  follow_right:
    taskwork: formation_tasks:Follow
    params: {target: lead_t, behind: 500, left: -500}

  column:                         # 13
    team: true
    when: progress >= 3000
    until: progress >= 6000
    children: [search_c]
    terminate: S3

  search_c:                       # 17
    team: true
    taskwork: formation_tasks:Search
    until: peers_seen >= 2
    next: [line_walk]

  line_walk:                      # 21
    team: true
    when: peers_seen >= 2
    children: [lead_c, follow_1, follow_2]
    allocate: {use: SF2, label: e}

  lead_c:
    taskwork: formation_tasks:Lead
  follow_1:
    taskwork: formation_tasks:Follow
    params: {target: lead_c, behind: 600, left: 0}
  follow_2:
    taskwork: formation_tasks:Follow
    params: {target: follow_1, behind: 600, left: 0}

configurations:
  "1": {doc: "Table II configuration 1", points: {a: SF1, b: SF1, d: SF2, c: SF1, e: SF2}}
  "2": {doc: "Table II configuration 2", points: {a: SF1, b: SF9, d: SF2, c: SF1, e: SF2}}
  "3": {doc: "Table II configuration 3 (the same binding as 2)", points: {a: SF1, b: SF9, d: SF2, c: SF1, e: SF2}}
  "4": {doc: "Table II configuration 4", points: {a: SF5, b: SF1, d: SF2, c: SF1, e: SF2}}
  "5": {doc: "Table II configuration 5", points: {a: SF8, b: SF9, d: SF3, c: SF1, e: SF2}}
  "6": {doc: "Table II configuration 6", points: {a: SF1, b: SF7, d: SF3, c: SF4, e: SF6}}
  "7": {doc: "Table II configuration 7", points: {a: SF5, b: SF1, d: SF2, c: SF5, e: SF2}}
  vote: {doc: "not in Table II: S1 (a called vote) at every choice point", points: {a: S1, b: S1, d: SF2, c: S1, e: SF2}}
  market: {doc: "not in Table II: S2 market allocation at both allocation points", points: {a: SF1, b: SF1, d: S2, c: SF1, e: S2}}

settings:
  join_timeout: 30
  mission_timeout: 600
