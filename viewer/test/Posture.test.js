// Unit tests of the body pose: arms lowered from a T-pose, pose.head and pose.eyes on bones.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import * as THREE from 'three';
import { Posture } from '../src/Posture.js';

/** A Mixamo-named skeleton in T-pose, facing +Z; the spine bone is turned to give raw bones
 * axes that differ from the model's. */
function skeleton() {

	const root = new THREE.Group();
	const bone = ( name, parent, x, y, z ) => {

		const b = new THREE.Bone();
		b.name = name;
		b.position.set( x, y, z );
		parent.add( b );
		return b;

	};
	const hips = bone( 'mixamorig:Hips', root, 0, 1, 0 );
	const spine = bone( 'mixamorig:Spine2', hips, 0, 0.3, 0 );
	spine.quaternion.setFromAxisAngle( new THREE.Vector3( 1, 0, 0 ), 0.3 );
	const neck = bone( 'mixamorig:Neck', spine, 0, 0.2, 0 );
	const head = bone( 'mixamorig:Head', neck, 0, 0.1, 0 );
	bone( 'mixamorig:LeftEye', head, 0.03, 0.1, 0.08 );
	const leftArm = bone( 'mixamorig:LeftArm', spine, 0.15, 0.15, 0 );
	bone( 'mixamorig:LeftForeArm', leftArm, 0.25, 0, 0 );
	const rightArm = bone( 'mixamorig:RightArm', spine, - 0.15, 0.15, 0 );
	bone( 'mixamorig:RightForeArm', rightArm, - 0.25, 0, 0 );
	root.updateWorldMatrix( true, true );
	return root;

}

/** World direction from one bone to another. */
function direction( root, from, to ) {

	root.updateWorldMatrix( true, true );
	const a = root.getObjectByName( from ).getWorldPosition( new THREE.Vector3() );
	const b = root.getObjectByName( to ).getWorldPosition( new THREE.Vector3() );
	return b.sub( a ).normalize();

}

test( 'arms standing out sideways are lowered to hang by the body', () => {

	const root = skeleton();
	const posture = new Posture( root );
	assert.equal( posture.relaxArms(), true );
	for ( const side of [ 'Left', 'Right' ] ) {

		const d = direction( root, `mixamorig:${ side }Arm`, `mixamorig:${ side }ForeArm` );
		assert.ok( d.y < - 0.95, `${ side } arm points ${ d.toArray() }` );
		assert.ok( Math.sign( d.x ) === ( side === 'Left' ? 1 : - 1 ), 'the arm crossed the body' );

	}

	assert.equal( posture.relaxArms(), false, 'arms already down are left alone' );

} );

test( 'pose.head turns the head in the model frame whatever the bone axes', () => {

	const root = skeleton();
	const posture = new Posture( root );
	const head = root.getObjectByName( 'mixamorig:Head' );
	const rest = head.getWorldQuaternion( new THREE.Quaternion() );
	const turn = new THREE.Quaternion().setFromAxisAngle( new THREE.Vector3( 0, 1, 0 ), 0.4 );
	posture.applyPose( turn.toArray(), null );
	root.updateWorldMatrix( true, true );
	const now = head.getWorldQuaternion( new THREE.Quaternion() );
	const delta = now.multiply( rest.clone().invert() );
	assert.ok( delta.angleTo( turn ) < 1e-3, `head turned by ${ delta.toArray() }` );
	posture.applyPose( [ 0, 0, 0, 1 ], null );
	root.updateWorldMatrix( true, true );
	assert.ok( head.getWorldQuaternion( new THREE.Quaternion() ).angleTo( rest ) < 1e-6, 'identity is the rest pose' );

} );

test( 'pose.eyes turns the eye bones', () => {

	const root = skeleton();
	const posture = new Posture( root );
	const eye = root.getObjectByName( 'mixamorig:LeftEye' );
	const look = new THREE.Quaternion().setFromAxisAngle( new THREE.Vector3( 1, 0, 0 ), - 0.2 );
	posture.applyPose( null, look.toArray() );
	const forward = new THREE.Vector3( 0, 0, 1 ).applyQuaternion( eye.getWorldQuaternion( new THREE.Quaternion() ) );
	const spineTilt = new THREE.Vector3( 0, 0, 1 ).applyQuaternion( root.getObjectByName( 'mixamorig:Spine2' ).getWorldQuaternion( new THREE.Quaternion() ) );
	assert.ok( forward.y > spineTilt.y + 0.15, 'the eye looks up' );

} );

test( 'a head without bones turns as a whole about its neck, the pivot staying put', () => {

	// A 'head' from y 1.4 to 1.8 on a 'neck' from 1.0: a target moves the head's vertices only.
	const geometry = new THREE.BoxGeometry( 0.3, 0.8, 0.3, 1, 8, 1 ).translate( 0, 1.4, 0 );
	const position = geometry.attributes.position;
	const smile = new Float32Array( position.count * 3 );
	for ( let i = 0; i < position.count; i ++ ) if ( position.getY( i ) > 1.39 ) smile[ 3 * i + 1 ] = 0.01;
	geometry.morphAttributes.position = [ new THREE.BufferAttribute( smile, 3 ) ];
	geometry.morphTargetsRelative = true;
	const root = new THREE.Group();
	root.add( new THREE.Mesh( geometry ) );
	root.position.set( 0.5, - 0.2, 0 );
	root.scale.setScalar( 2 );
	const posture = new Posture( root );
	assert.ok( posture.pivot, 'a morphing head without bones gets a pivot' );
	assert.ok( Math.abs( posture.pivot.y - ( 1.4 + 0.2 * 0.4 ) ) < 1e-3, `pivot ${ posture.pivot.toArray() }` );
	const world = ( local ) => root.localToWorld( local.clone() );
	root.updateWorldMatrix( true, true );
	const pivot = world( posture.pivot );
	const crown = world( new THREE.Vector3( 0, 1.8, 0.15 ) );
	const turn = new THREE.Quaternion().setFromAxisAngle( new THREE.Vector3( 1, 0, 0 ), 0.3 );
	posture.applyPose( turn.toArray(), null );
	root.updateWorldMatrix( true, true );
	assert.ok( world( posture.pivot ).distanceTo( pivot ) < 1e-6, 'the pivot stays put' );
	assert.ok( world( new THREE.Vector3( 0, 1.8, 0.15 ) ).distanceTo( crown ) > 0.1, 'the crown moves' );
	posture.applyPose( [ 0, 0, 0, 1 ], null );
	root.updateWorldMatrix( true, true );
	assert.ok( world( new THREE.Vector3( 0, 1.8, 0.15 ) ).distanceTo( crown ) < 1e-6, 'identity is the rest pose' );

} );

test( 'a skinned model without a head bone is not turned as a whole', () => {

	const mesh = new THREE.SkinnedMesh( new THREE.BoxGeometry( 1, 1, 1 ) );
	const root = new THREE.Group();
	root.add( mesh );
	assert.equal( new Posture( root ).pivot, null );

} );
