// Unit tests of name matching and weight writing, on plain objects shaped like three.js meshes.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import { MorphDriver } from '../src/MorphDriver.js';

function mesh( names ) {

	return {
		isMesh: true,
		morphTargetDictionary: Object.fromEntries( names.map( ( n, i ) => [ n, i ] ) ),
		morphTargetInfluences: new Array( names.length ).fill( 0 ),
	};

}

function root( ...meshes ) {

	return { traverse: ( visit ) => meshes.forEach( visit ) };

}

test( 'canonical names agree across exporter spellings', () => {

	const same = [ 'blendShape1.mouthSmile_L', 'mouthSmileLeft', 'Face.mouthSmile_L', 'mouthSmile.L', 'mouthSmile-L' ];
	assert.deepEqual( new Set( same.map( MorphDriver.canonicalName ) ), new Set( [ 'mouthsmileleft' ] ) );
	assert.equal( MorphDriver.canonicalName( 'JawOpen' ), MorphDriver.canonicalName( 'jawOpen' ) );
	assert.notEqual( MorphDriver.canonicalName( 'mouthSmile_R' ), MorphDriver.canonicalName( 'mouthSmile_L' ) );

} );

test( 'drives every mesh that has a rig target, by exact name first', () => {

	const head = mesh( [ 'JawOpen', 'Face.browInnerUp' ] );
	const teeth = mesh( [ 'blendShape2.jawOpen' ] );
	const driver = new MorphDriver( root( head, teeth ) );
	assert.deepEqual( driver.targetNames, [ 'JawOpen', 'Face.browInnerUp', 'blendShape2.jawOpen' ] );
	const { bound, unbound } = driver.bind( [ 'JawOpen', 'Face.browInnerUp', 'cheekPuff' ] );
	assert.deepEqual( bound, [ 'JawOpen', 'Face.browInnerUp' ] );
	assert.deepEqual( unbound, [ 'cheekPuff' ] );
	driver.apply( [ 0.5, 0.25, 1.0 ] );
	assert.deepEqual( head.morphTargetInfluences, [ 0.5, 0.25 ] );
	// The teeth have no exact 'JawOpen' but the same canonical name.
	assert.deepEqual( teeth.morphTargetInfluences, [ 0.5 ] );
	assert.deepEqual( driver.influences(), { JawOpen: 0.5, 'Face.browInnerUp': 0.25, 'blendShape2.jawOpen': 0.5 } );

} );

test( 'canonical names bind a canonical rig to a variant-named mesh', () => {

	const head = mesh( [ 'blendShape1.mouthSmile_L', 'blendShape1.mouthSmile_R' ] );
	const driver = new MorphDriver( root( head ) );
	driver.bind( [ 'mouthSmileRight', 'mouthSmileLeft' ] );
	driver.apply( [ 0.9, 0.1 ] );
	assert.deepEqual( head.morphTargetInfluences, [ 0.1, 0.9 ] );

} );

test( 'a model with none of the rig targets binds nothing', () => {

	const driver = new MorphDriver( root( mesh( [ 'Key 1', 'squash' ] ) ) );
	assert.deepEqual( driver.bind( [ 'happy', 'sad' ] ).bound, [] );

} );

test( 'the profile is guessed from the names', () => {

	assert.equal( MorphDriver.guessProfile( [ 'JawOpen', 'blendShape1.mouthSmile_L', 'eyeBlink_L' ] ), 'arkit' );
	assert.equal( MorphDriver.guessProfile( [ 'happy', 'angry', 'aa', 'ih', 'ou' ] ), 'vrm' );
	assert.equal( MorphDriver.guessProfile( [ 'happy', 'sad', 'angry', 'mouthOpen' ] ), 'emotion' );

} );

test( 'a model with emotion, ARKit and VRM targets (the default face) gets the emotion profile', () => {

	assert.equal( MorphDriver.guessProfile( [ 'jawOpen', 'mouthSmileLeft', 'browInnerUp', 'happy', 'sad', 'angry', 'afraid', 'surprised', 'mouthOpen', 'aa', 'ih', 'ou', 'ee', 'oh', 'blink' ] ), 'emotion' );
	assert.equal( MorphDriver.guessProfile( [ 'happy', 'sad', 'angry', 'surprised', 'relaxed', 'aa', 'ih', 'ou', 'ee', 'oh' ] ), 'vrm' );

} );

test( 'VRoid shape keys pick the vrm profile', () => {

	assert.equal( MorphDriver.guessProfile( [ 'Fcl_ALL_Neutral', 'Fcl_ALL_Joy', 'Fcl_MTH_A', 'Fcl_EYE_Close' ] ), 'vrm' );
	assert.equal( MorphDriver.guessProfile( [ 'Fcl_Hair_Short' ] ), 'emotion' );

} );
