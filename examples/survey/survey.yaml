# A mixed team: two Sony AIBOs and two Player/Stage pioneers on one mission. Every robot walks a
# leg of its own out along +x and back again; each step is the team's (S3 waits until every
# member has finished its leg before the team goes on), and none needs one robot to see another,
# so robots of different worlds (the simulated AIBOs' and Stage's) can share it.
#
#   bite run examples/survey/survey.yaml                  # AIBOs simulated, pioneers on a Stage started for them
#   bite run examples/survey/survey.yaml --driver kinematic   # the AIBOs as kinematic robots instead
#
# The robots that name no driver take the run's --driver; the pioneers name theirs.
mission: survey
doc: Two AIBOs and two Stage pioneers each walk a leg out and back, in step as a team.

robots:
  - {id: aibo1, color: pink, start: [0, 600, 0]}
  - {id: aibo2, color: blue, start: [0, -600, 0]}
  - {id: pioneer1, driver: player, start: [0, 1500, 0]}
  - {id: pioneer2, driver: player, start: [0, -1500, 0]}

facts:
  walked: {type: number, merge: local, doc: "mm this robot has walked on its current leg"}

start: ready

behaviors:
  ready:
    team: true
    taskwork: survey_tasks:Ready
    next: [out]
  out:
    team: true
    taskwork: survey_tasks:Leg
    params: {distance: 1000}
    next: [back]
    terminate: S3
  back:
    team: true
    taskwork: survey_tasks:Leg
    params: {distance: -1000}
    terminate: S3

settings:
  join_timeout: 30
  mission_timeout: 180
