# The formation task with an emergency: the same course (formation.yaml), and an obstacle that
# only one robot sees. While the team walks in triangle, the robot in the right-hand slot
# (follow_right) passes x = 2000 mm and sees an obstacle: a fact of its own perception
# (merge: local), which the others do not share. The triangle's interrupt makes that robot leave
# the triangle at once and alarm the team; the others switch on the alarm, with no termination
# protocol; the whole team halts and regroups (regroup), then goes on (resume: next: the
# triangle's own choice point picks triangle again, or the column past 3000 mm).
#
#   bite run examples/formation/formation_emergency.yaml --driver kinematic --speed 10
#
# The summary then shows the interrupt ("interrupt  triangle -> regroup, seen by ...") and each
# robot's --json gives its preemptions.
mission: formation-emergency
doc: Three robots walk 6 m in triangle, then in column; one sees an obstacle, the team halts and regroups.

robots:
  - {id: a, color: pink, start: [0, 0, 0]}
  - {id: b, color: blue, start: [0, 600, 0]}
  - {id: c, color: yellow, start: [0, -600, 0]}

facts:
  progress: {type: number, merge: max, doc: "mm covered along the course (the team's furthest)"}
  peers_seen: {type: number, merge: local, doc: "teammates this robot has seen in its current search"}
  formation_error: {type: number, report: true, doc: "mm between this follower and its slot, as it sees it"}
  head_pan: {type: number, merge: local, doc: "this robot's head pan (rad), from its sensors; SF3 exchanges it"}
  obstacle: {type: number, merge: local, doc: "1 while this robot sees the obstacle (its own perception)"}
  cleared: {type: number, merge: max, doc: "1 once the team has regrouped past the obstacle"}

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
    interrupts:
      - {when: "obstacle > 0", do: regroup, resume: next}

  regroup:                        # the emergency's handler, run by the triangle's subteam
    team: true
    taskwork: emergency_tasks:Regroup
    params: {seconds: 1.0}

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
    taskwork: emergency_tasks:Spotter
    params: {target: lead_t, behind: 500, left: -500, obstacle_at: 2000}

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
