// The Dockerfile checked offline with BuildKit's own parser, instruction parser and linter (no Docker
// engine runs on our machines): cd deploy/dockerfile_check && go run . ../../Dockerfile
// Exit 0 only when it parses and no lint rule warns.
package main

import (
	"fmt"
	"os"

	"github.com/moby/buildkit/frontend/dockerfile/instructions"
	"github.com/moby/buildkit/frontend/dockerfile/linter"
	"github.com/moby/buildkit/frontend/dockerfile/parser"
)

func main() {
	f, err := os.Open(os.Args[1])
	if err != nil {
		panic(err)
	}
	res, err := parser.Parse(f)
	if err != nil {
		fmt.Println("parse error:", err)
		os.Exit(1)
	}
	for _, w := range res.Warnings {
		fmt.Println("warning:", w.Short)
	}
	problems := 0
	lint := linter.New(&linter.Config{Warn: func(rule, desc, url, msg string, loc []parser.Range) {
		fmt.Printf("lint %s: %s (line %d)\n", rule, msg, loc[0].Start.Line)
		problems++
	}})
	stages, metaArgs, err := instructions.Parse(res.AST, lint)
	if err != nil {
		fmt.Println("instruction error:", err)
		os.Exit(1)
	}
	fmt.Printf("ok: %d stage(s), %d global ARG(s), %d lint warnings\n", len(stages), len(metaArgs), problems)
	for _, s := range stages {
		fmt.Printf("stage FROM %s: %d commands\n", s.BaseName, len(s.Commands))
	}
	if problems > 0 {
		os.Exit(1)
	}
}
