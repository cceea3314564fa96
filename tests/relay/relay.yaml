# A small relay for `bite chaos` on a spec other than the formation: three robots vote (S1) on
# whether to race, share the legs out by auction (S2), and wait for each other (S3). Its facts
# (legs, ready) are not the formation's, so a forger must derive its forgeries from this spec.
mission: relay
doc: Three robots vote to race, auction the legs, run them and wait for each other.

robots:
  - {id: a, start: [0, 0, 0]}
  - {id: b, start: [0, 600, 0]}
  - {id: c, start: [0, -600, 0]}

facts:
  legs: {type: number, merge: max, doc: "legs run so far (the team's most)"}
  ready: {type: bool, initial: false, merge: latest, doc: "the team has mustered"}

start: muster

behaviors:
  muster:
    team: true
    taskwork: relay_tasks:Muster
    next: [race, rest]
    decide: S1

  race:
    team: true
    when: legs < 3
    children: [first_leg, second_leg, third_leg]
    allocate: S2
    terminate: S3

  rest:
    team: true
    when: legs >= 3
    taskwork: relay_tasks:Muster

  first_leg: {taskwork: relay_tasks:Leg, params: {leg: 1}}
  second_leg: {taskwork: relay_tasks:Leg, params: {leg: 2}}
  third_leg: {taskwork: relay_tasks:Leg, params: {leg: 3}}
