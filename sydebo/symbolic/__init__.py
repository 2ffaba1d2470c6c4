"""The symbolic layer: PDDL domains, scene-to-problem generation, causal-graph task decomposition.

Typical use::

    from sydebo.scenes import load_scene
    from sydebo.symbolic import problem_from_scene, load_task, decompose

    problem = problem_from_scene(load_scene("clutter"))
    task = load_task(problem.domain_file, problem.problem_text)
    for subtask in decompose(task):        # pyperplan Tasks, in rank order
        print(subtask.objects, subtask.goals)

See docs/symbolic.md.
"""

from sydebo.symbolic.causal_graph import (
    CausalGraph,
    Pruning,
    Subtask,
    causal_graph,
    decompose,
    fact_arguments,
    fact_predicate,
    plan_by_decomposition,
)
from sydebo.symbolic.domains import conveyor_domain, sorting_domain
from sydebo.symbolic.errors import (
    PDDLError,
    ProblemGenerationError,
    SymbolicError,
    UnreachableGoalError,
)
from sydebo.symbolic.obstruction import ApproachModel, Prism, approach_volumes, obstructions
from sydebo.symbolic.problems import SymbolicProblem, arrival_order, destinations, problem_from_scene
from sydebo.symbolic.task import GroundedTask, load_task

__all__ = [
    "ApproachModel",
    "CausalGraph",
    "GroundedTask",
    "PDDLError",
    "Prism",
    "ProblemGenerationError",
    "Pruning",
    "Subtask",
    "SymbolicError",
    "SymbolicProblem",
    "UnreachableGoalError",
    "approach_volumes",
    "arrival_order",
    "causal_graph",
    "conveyor_domain",
    "decompose",
    "destinations",
    "fact_arguments",
    "fact_predicate",
    "load_task",
    "obstructions",
    "plan_by_decomposition",
    "problem_from_scene",
    "sorting_domain",
]
